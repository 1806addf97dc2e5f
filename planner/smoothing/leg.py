"""Legs through stage 3's geometry: smooth, certify, repair, fall back.

``smooth_leg`` does one leg (the per-leg API for benchmarks); ``smooth_legs`` does a route's legs
with one batched certification of all first shapes (one vectorised exact pass instead of one per
leg), then repairs only the legs that failed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from planner.settings import SmoothingSettings
from planner.smoothing.curve import Curve, dedupe
from planner.smoothing.methods import Smoother, make_smoother
from planner.smoothing.repair import (
    Checked,
    check,
    check_many,
    into_region,
    raw_with_stops,
    repair,
    rounded_corners,
)
from planner.smoothing.types import LegProblem, SmoothedLeg
from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]


def leg_problem(
    polyline: FloatArray,
    world: ClearanceWorld,
    margin: float,
    ceiling: float | None,
    *,
    max_curvature: float = 0.1,
    start_tangent: FloatArray | None = None,
    end_tangent: FloatArray | None = None,
    bounds: tuple[FloatArray, FloatArray] | None = None,
) -> LegProblem:
    """The checked inputs of one leg (a clear error for a degenerate polyline)."""
    raw = dedupe(np.asarray(polyline, dtype=np.float64))
    if raw.ndim != 2 or len(raw) < 2 or not np.all(np.isfinite(raw)):
        raise ValueError("polyline: a leg needs at least two distinct finite 3-D points")
    return LegProblem(raw, world, margin, ceiling, max_curvature, _unit(start_tangent), _unit(end_tangent), bounds)


def smooth_leg(
    polyline: FloatArray,
    world: ClearanceWorld,
    margin: float,
    ceiling: float | None,
    method: str,
    settings: SmoothingSettings,
    *,
    max_curvature: float = 0.1,
    start_tangent: FloatArray | None = None,
    end_tangent: FloatArray | None = None,
    bounds: tuple[FloatArray, FloatArray] | None = None,
) -> SmoothedLeg:
    """The certified flown shape of one leg by ``method`` (raw, uniform, fixed-knot, adaptive).

    Tangents (unit vectors) ask for a fly-through at that end; if no certified shape keeps them, the
    leg is returned with ``tangents_kept = False`` and the UAV must stop at that node.
    """
    problem = leg_problem(polyline, world, margin, ceiling, max_curvature=max_curvature,
                          start_tangent=start_tangent, end_tangent=end_tangent, bounds=bounds)
    return smooth_legs([problem], method, settings)[0]


def smooth_legs(problems: Sequence[LegProblem], method: str, settings: SmoothingSettings) -> list[SmoothedLeg]:
    """Every leg's certified shape; the first shapes are certified together in one batch."""
    smoother = make_smoother(method, settings)
    t0 = time.process_time()
    shapes = [into_region(smoother.smooth(p), p) for p in problems]
    verdicts = check_many(shapes, problems)
    share = (time.process_time() - t0) / max(len(problems), 1)
    out = []
    for p, first in zip(problems, verdicts, strict=True):
        t1 = time.process_time()
        leg = _finish(smoother, method, p, first)
        out.append(replace(leg, compute_time=share + time.process_time() - t1))
    return out


def _finish(smoother: Smoother, method: str, problem: LegProblem, first: Checked) -> SmoothedLeg:
    """Repair a failed first shape, then fall back; the leg's result."""
    want_tangents = problem.start_tangent is not None or problem.end_tangent is not None
    fallback: str | None = None
    result, rounds = repair(smoother, problem, first)
    tangents_kept = want_tangents
    if not result.ok and want_tangents:
        free = replace(problem, start_tangent=None, end_tangent=None)
        result, more = repair(smoother, free, check(into_region(smoother.smooth(free), free), free))
        rounds += more
        tangents_kept = False
        problem = free
    if not result.ok:
        tangents_kept = False
        rounded: Checked | None = rounded_corners(problem)
        if rounded is not None:
            fallback = f"{method} shape failed certification ({result.reason}); flown as raw path with rounded corners"
            result = rounded
        else:
            fallback = f"{method} shape failed certification ({result.reason}); flown as raw path, stopping at corners"
            result = raw_with_stops(problem)
    if method == "raw":
        tangents_kept = False
    curve: Curve = result.curve
    kappa = curve.max_curvature()
    return SmoothedLeg(
        method=method,
        curve=curve,
        raw=problem.raw,
        length=curve.length,
        raw_length=float(np.linalg.norm(np.diff(problem.raw, axis=0), axis=1).sum()),
        max_curvature=kappa,
        min_clearance=result.min_clearance,
        certified_margin=result.margin_used,
        fallback=fallback,
        repairs=rounds,
        curvature_over_limit=kappa > problem.max_curvature * (1.0 + 1e-9),
        tangents_kept=tangents_kept and want_tangents,
        compute_time=0.0,
    )


def _unit(v: FloatArray | None) -> FloatArray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    return a / n if n > 1e-12 else None
