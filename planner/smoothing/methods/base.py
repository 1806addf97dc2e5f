"""The smoothing interface: shape a leg, and reshape it locally where certification failed."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from planner.smoothing.curve import Curve
from planner.smoothing.fit import (
    clamped_knots,
    constrained_lsq,
    end_constraints,
    resample,
    spline_curve,
    spread_knots,
)
from planner.smoothing.types import LegProblem

FloatArray = NDArray[np.float64]


class Smoother(Protocol):
    """One method of Table 2."""

    name: str

    def smooth(self, problem: LegProblem) -> Curve:
        """The method's shape for the leg (ends exactly at the leg's nodes)."""
        ...

    def repair(self, problem: LegProblem, curve: Curve, failures: list[float]) -> Curve:
        """A locally corrected shape after certification failed at the parameters ``failures``."""
        ...


def tighten_towards_raw(problem: LegProblem, curve: Curve, failures: list[float]) -> Curve:
    """The generic repair: insert knots where it failed and refit there to the (certified) raw path.

    Outside windows around the failures the target is the current curve, so the shape elsewhere is
    kept; inside, the target is the raw polyline with weights growing with every attempt.
    """
    xi, raw_pts = resample(problem.raw, step=1.0)
    target = curve.points(xi)
    weights = np.ones(len(xi))
    attempt = len(failures)
    half = 0.04 * attempt
    for f in failures:
        near = np.abs(xi - f) <= half
        target[near] = raw_pts[near]
        weights[near] = 4.0**attempt
    interior = np.concatenate([curve.spline.t[4:-4] if curve.degree == 3 else np.zeros(0), failures,
                               [f - half / 2 for f in failures], [f + half / 2 for f in failures]])
    knots = clamped_knots(spread_knots(np.asarray(interior, dtype=np.float64), xi, min_samples=2))
    cons = end_constraints(len(knots) - 4, problem.raw[0], problem.raw[-1],
                           problem.start_tangent, problem.end_tangent)
    return spline_curve(knots, constrained_lsq(xi, target, knots, cons, weights))
