"""Baseline: the uniform cubic B-spline whose control polygon is the raw waypoint sequence."""

from __future__ import annotations

import itertools

import numpy as np

from planner.smoothing.curve import Curve, dedupe
from planner.smoothing.fit import clamped_knots, spline_curve
from planner.smoothing.methods.base import tighten_towards_raw
from planner.smoothing.types import LegProblem


class UniformBSpline:
    """Open-uniform knots, control points = raw waypoints (the classic corner-cutting B-spline).

    Too few waypoints for a cubic (fewer than 4) get the chord's thirds added; at a fly-through node
    the second control point is moved onto the node's tangent ray at the first segment's length / 3.
    """

    name = "uniform"

    def smooth(self, problem: LegProblem) -> Curve:
        p = dedupe(problem.raw)
        if len(p) < 4:
            dense = [p[0]]
            for a, b in itertools.pairwise(p):
                dense += [a + (b - a) / 3.0, a + 2.0 * (b - a) / 3.0, b]
            p = np.asarray(dense)
        p = p.copy()
        if problem.start_tangent is not None:
            p[1] = p[0] + problem.start_tangent * np.linalg.norm(p[1] - p[0])
        if problem.end_tangent is not None:
            p[-2] = p[-1] - problem.end_tangent * np.linalg.norm(p[-1] - p[-2])
        n = len(p)
        interior = np.linspace(0.0, 1.0, n - 2)[1:-1]
        return spline_curve(clamped_knots(interior), p)

    def repair(self, problem: LegProblem, curve: Curve, failures: list[float]) -> Curve:
        return tighten_towards_raw(problem, curve, failures)
