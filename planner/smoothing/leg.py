"""One leg through stage 3's geometry: smooth, certify, repair, fall back (per-leg API)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from planner.settings import SmoothingSettings
from planner.smoothing.curve import dedupe
from planner.smoothing.methods import make_smoother
from planner.smoothing.repair import Checked, check, raw_with_stops, repair, rounded_corners
from planner.smoothing.types import ClearanceWorld, LegProblem, SmoothedLeg

FloatArray = NDArray[np.float64]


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
    t0 = time.perf_counter()
    raw = dedupe(np.asarray(polyline, dtype=np.float64))
    if len(raw) < 2:
        raise ValueError("polyline: a leg needs at least two distinct points")
    smoother = make_smoother(method, settings)
    problem = LegProblem(raw, world, margin, ceiling, max_curvature, _unit(start_tangent), _unit(end_tangent),
                         bounds)
    want_tangents = problem.start_tangent is not None or problem.end_tangent is not None
    fallback: str | None = None
    result, rounds = repair(smoother, problem, check(smoother.smooth(problem), problem))
    tangents_kept = want_tangents
    if not result.ok and want_tangents:
        free = replace(problem, start_tangent=None, end_tangent=None)
        result, more = repair(smoother, free, check(smoother.smooth(free), free))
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
    curve = result.curve
    kappa = curve.max_curvature()
    return SmoothedLeg(
        method=method,
        curve=curve,
        raw=raw,
        length=curve.length,
        raw_length=float(np.linalg.norm(np.diff(raw, axis=0), axis=1).sum()),
        max_curvature=kappa,
        min_clearance=result.min_clearance,
        certified_margin=result.margin_used,
        fallback=fallback,
        repairs=rounds,
        curvature_over_limit=kappa > max_curvature * (1.0 + 1e-9),
        tangents_kept=tangents_kept and (start_tangent is not None or end_tangent is not None),
        compute_time=time.perf_counter() - t0,
    )


def _unit(v: FloatArray | None) -> FloatArray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    return a / n if n > 1e-12 else None
