"""The paper's method: adaptive cubic B-spline (eq. 23-25) on the raw leg.

0. (``adaptive`` only, not ``adaptive-paper``) the raw leg is string-pulled inside its corridor at
   margin + ``SHORTCUT_BUFFER`` (``planner.smoothing.shortcut``, stage 1's segment query) and that
   certified polyline is what steps 1-3 fit: the paper fits the raw path itself, which keeps a
   wandering metaheuristic path's detours; the buffer leaves room to round the pulled corners.
1. Chord-length samples of the raw path; initial interior knots at its corners.
2. Least-squares fit; knots are inserted where the fit error exceeds ``FIT_TOLERANCE`` (at the
   sample of largest error in the span) and redundant knots, whose removal keeps the fit within the
   tolerance, are dropped.
3. Eq. 24 is minimised on that knot vector (``planner.smoothing.eq24``).
Repair (after a failed certification) inserts knots at the failures, raises the clearance buffer
and the local fit weights there, and minimises again from the current shape.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from planner.settings import SmoothingSettings
from planner.smoothing import fit
from planner.smoothing.curve import Curve
from planner.smoothing.eq24 import Eq24
from planner.smoothing.fit import clamped_knots, constrained_lsq, end_constraints, spline_curve, spread_knots
from planner.smoothing.shortcut import shortcut
from planner.smoothing.types import LegProblem

FloatArray = NDArray[np.float64]

SAMPLE_STEP = 2.0  # metres between raw samples
FIT_TOLERANCE = 1.0  # metres: knot insertion / removal threshold of the least-squares fit ...
FIT_TOLERANCE_SHARE = 0.02  # ... or this share of the raw length if larger (eq. 24 moves further anyway)
INSERT_ROUNDS = 6
SHORTCUT_BUFFER = 2.0  # metres above the margin that the string-pulled corridor keeps
REPAIR_BUFFER_STEP = 0.5  # metres more clearance buffer per repair attempt


class AdaptiveBSpline:
    """Adaptive-knot cubic B-spline minimising eq. 24 (``pull``: on the string-pulled raw leg)."""

    def __init__(self, settings: SmoothingSettings, pull: bool = True) -> None:
        self.settings = settings
        self.pull = pull
        self.name = "adaptive" if pull else "adaptive-paper"
        self._pulled: dict[bytes, FloatArray] = {}

    def target(self, problem: LegProblem) -> LegProblem:
        """The leg with the polyline the spline is fitted to: the raw one, or its string-pulled one.

        For ``adaptive-paper`` the raw polyline is fitted as the paper does.
        """
        world = problem.world
        if not self.pull or len(problem.raw) < 3:
            return problem
        key = problem.raw.tobytes() + np.float64(problem.margin).tobytes()
        if key not in self._pulled:
            self._pulled[key] = shortcut(problem.raw, world, problem.margin + SHORTCUT_BUFFER)
        return replace(problem, raw=self._pulled[key])

    # -- knots -------------------------------------------------------------------------------

    def _fit(self, problem: LegProblem, xi: FloatArray, pts: FloatArray, interior: FloatArray) -> FloatArray:
        knots = clamped_knots(interior)
        cons = end_constraints(len(knots) - 4, problem.raw[0], problem.raw[-1],
                               problem.start_tangent, problem.end_tangent)
        return constrained_lsq(xi, pts, knots, cons)

    def _fit_error(self, xi: FloatArray, pts: FloatArray, interior: FloatArray, ctrl: FloatArray) -> FloatArray:
        out: FloatArray = np.linalg.norm(spline_curve(clamped_knots(interior), ctrl).points(xi) - pts, axis=1)
        return out

    def adapt_knots(self, problem: LegProblem, xi: FloatArray, pts: FloatArray) -> FloatArray:
        """Interior knots: corners, plus insertions where the fit is poor, minus redundant ones."""
        raw_length = float(np.linalg.norm(np.diff(problem.raw, axis=0), axis=1).sum())
        tol = max(FIT_TOLERANCE, FIT_TOLERANCE_SHARE * raw_length)
        interior = spread_knots(fit.turning_parameters(problem.raw), xi)
        for _ in range(INSERT_ROUNDS):
            err = self._fit_error(xi, pts, interior, self._fit(problem, xi, pts, interior))
            if err.max() <= tol:
                break
            edges = np.concatenate([[0.0], interior, [1.0]])
            span = np.clip(np.searchsorted(edges, xi, side="right") - 1, 0, len(edges) - 2)
            new = []
            for j in np.unique(span[err > tol]):
                inside = np.flatnonzero(span == j)
                new.append(xi[inside[np.argmax(err[inside])]])
            grown = spread_knots(np.concatenate([interior, new]), xi)
            if len(grown) == len(interior):
                break
            interior = grown
        for k in list(interior):
            trial = interior[interior != k]
            err = self._fit_error(xi, pts, trial, self._fit(problem, xi, pts, trial))
            if err.max() <= tol:
                interior = trial
        return interior

    # -- eq. 24 ------------------------------------------------------------------------------

    def _problem(self, problem: LegProblem, xi: FloatArray, pts: FloatArray, interior: FloatArray,
                 buffer: float) -> Eq24:
        knots = clamped_knots(interior)
        cons = end_constraints(len(knots) - 4, problem.raw[0], problem.raw[-1],
                               problem.start_tangent, problem.end_tangent)
        raw_length = float(np.linalg.norm(np.diff(problem.raw, axis=0), axis=1).sum())
        return Eq24(self.settings, problem.world, xi, pts, knots, cons, raw_length, problem.max_curvature,
                    problem.margin, problem.margin + buffer, problem.bounds)

    def smooth(self, problem: LegProblem) -> Curve:
        problem = self.target(problem)
        if len(problem.raw) == 2 and problem.start_tangent is None and problem.end_tangent is None:
            a, b = problem.raw
            return spline_curve(clamped_knots(np.zeros(0)), np.array([a, a + (b - a) / 3, a + 2 * (b - a) / 3, b]))
        xi, pts = fit.resample(problem.raw, SAMPLE_STEP)
        interior = self.adapt_knots(problem, xi, pts)
        return self._minimise(problem, xi, pts, interior)

    def _minimise(self, problem: LegProblem, xi: FloatArray, pts: FloatArray, interior: FloatArray) -> Curve:
        eq = self._problem(problem, xi, pts, interior, self.settings.clearance_buffer)
        x = eq.minimise(eq.cons.variables(self._fit(problem, xi, pts, interior)))
        return spline_curve(eq.knots, eq.cons.control_points(x))

    def repair(self, problem: LegProblem, curve: Curve, failures: list[float]) -> Curve:
        problem = self.target(problem)
        xi, pts = fit.resample(problem.raw, SAMPLE_STEP)
        attempt = len(failures)
        interior = spread_knots(np.concatenate([curve.spline.t[4:-4], failures]), xi)
        eq = self._problem(problem, xi, pts, interior, self.settings.clearance_buffer + REPAIR_BUFFER_STEP * attempt)
        for f in failures:
            near = np.abs(xi - f) <= 0.05 * attempt
            eq.fit_w[near] *= 3.0**attempt
        start = constrained_lsq(xi, curve.points(xi), eq.knots, eq.cons)
        x = eq.minimise(eq.cons.variables(start))
        return spline_curve(eq.knots, eq.cons.control_points(x))
