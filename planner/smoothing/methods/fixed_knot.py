"""Baseline: least-squares cubic B-spline on a fixed knot vector (no adaptation, no eq. 24)."""

from __future__ import annotations

import numpy as np

from planner.smoothing.curve import Curve, dedupe
from planner.smoothing.fit import clamped_knots, constrained_lsq, end_constraints, resample, spline_curve
from planner.smoothing.methods.base import tighten_towards_raw
from planner.smoothing.types import LegProblem

SPACING = 40.0  # metres of raw path per knot span


class FixedKnotBSpline:
    """Chord-length samples of the raw path fitted by least squares on uniform knots.

    The knot count is fixed by the leg (one span per ``SPACING`` m of raw path, at least one span
    per raw segment), so it does not adapt to where the path turns.
    """

    name = "fixed-knot"

    def smooth(self, problem: LegProblem) -> Curve:
        xi, pts = resample(problem.raw, step=2.0)
        length = float(np.linalg.norm(np.diff(dedupe(problem.raw), axis=0), axis=1).sum())
        spans = max(len(dedupe(problem.raw)) - 1, int(np.ceil(length / SPACING)), 1)
        spans = min(spans, max(1, len(xi) // 4))
        knots = clamped_knots(np.linspace(0.0, 1.0, spans + 1)[1:-1])
        cons = end_constraints(len(knots) - 4, problem.raw[0], problem.raw[-1],
                               problem.start_tangent, problem.end_tangent)
        return spline_curve(knots, constrained_lsq(xi, pts, knots, cons))

    def repair(self, problem: LegProblem, curve: Curve, failures: list[float]) -> Curve:
        return tighten_towards_raw(problem, curve, failures)
