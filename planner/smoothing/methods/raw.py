"""Baseline: the raw polyline flown as it is (corners are stops)."""

from __future__ import annotations

from planner.smoothing.curve import Curve
from planner.smoothing.types import LegProblem


class RawPolyline:
    """No smoothing: stage 1's certified polyline, degree 1."""

    name = "raw"

    def smooth(self, problem: LegProblem) -> Curve:
        return Curve.from_polyline(problem.raw)

    def repair(self, problem: LegProblem, curve: Curve, failures: list[float]) -> Curve:
        return Curve.from_polyline(problem.raw)  # stage 1 certified it; nothing to repair
