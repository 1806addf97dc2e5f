"""Clearance repair and the certified fallbacks: no uncertified leg leaves stage 3.

A shape is certified by stage 1's exact check on its certification polyline at the margin plus the
polyline's distance bound to the curve. A failing shape is repaired locally by its method (up to
``REPAIR_ATTEMPTS`` times); a leg that still fails falls back to the raw polyline with its corners
rounded within the corridor (cubic fillets, shrunk where they do not certify), and at worst to the
raw polyline itself flown with stops at its corners, which stage 1 certified.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline

from planner.smoothing.curve import Curve, dedupe
from planner.smoothing.methods.base import Smoother
from planner.smoothing.types import LegProblem
from planner.world.certify import certify_many

FloatArray = NDArray[np.float64]

REPAIR_ATTEMPTS = 4
FILLET_SHRINK_ROUNDS = 10
CERT_TOLERANCE = 0.05  # metres: certification polyline's distance bound target
CUSP_CURVATURE = 20.0  # 1/m: a turn radius under 5 cm is a cusp (direction reversal), a failed shape


@dataclass(frozen=True)
class Checked:
    """A shape and stage 1's verdict on it."""

    curve: Curve
    ok: bool
    min_clearance: float
    failure_xi: float | None
    margin_used: float
    reason: str | None


def check(curve: Curve, problem: LegProblem) -> Checked:
    """Certify the curve: its polyline at margin + the polyline-to-curve distance bound."""
    return check_many([curve], [problem])[0]


def check_many(curves: Sequence[Curve], problems: Sequence[LegProblem]) -> list[Checked]:
    """``check`` for many legs: legs of one world, margin and ceiling go to stage 1 in one batch.

    A curved leg's polyline is certified at margin + CERT_TOLERANCE (its distance bound is at most
    that by construction), a polyline flown as such at the margin: a verdict depends on the leg
    alone, never on which legs share its batch, so legs can be smoothed in any chunks or cached.
    """
    polys = [c.certification_polyline(CERT_TOLERANCE) for c in curves]
    groups: dict[tuple[int, float, float | None], list[int]] = {}
    for i, p in enumerate(problems):
        need = p.margin + (CERT_TOLERANCE if polys[i][2] > 0 else 0.0)
        groups.setdefault((id(p.world), need, p.ceiling), []).append(i)
    out: list[Checked | None] = [None] * len(curves)
    for (_, need, ceiling), idx in groups.items():
        world = problems[idx[0]].world
        certs = certify_many(world, [polys[i][0] for i in idx], need, ceiling)
        for i, cert in zip(idx, certs, strict=True):
            xi = polys[i][1]
            at = None
            kappa = curves[i].max_curvature()
            if cert.ok and kappa > CUSP_CURVATURE:  # a cusp: the direction reverses, not a flyable curve
                xi_tab = curves[i].arc_table()[0]
                at = float(xi_tab[int(np.argmax(curves[i].curvature(xi_tab)))])
                out[i] = Checked(curves[i], False, float(cert.min_clearance), at, need,
                                 f"a cusp (curvature {kappa:.0f} 1/m)")
                continue
            lo, hi = _region(problems[i])
            ctrl = curves[i].control_points
            outside = np.flatnonzero(np.any((ctrl < lo - 1e-12) | (ctrl > hi + 1e-12), axis=1))
            if cert.ok and len(outside):  # the convex-hull test of ``into_region`` failed
                at = float(np.clip(outside[0] / max(len(ctrl) - 1, 1), 0.0, 1.0))
                out[i] = Checked(curves[i], False, float(cert.min_clearance), at, need,
                                 "control polygon leaves the flight region")
                continue
            if not cert.ok and cert.index is not None:
                j = int(np.clip(cert.index, 0, len(xi) - 2))
                at = float((xi[j] + xi[j + 1]) / 2.0)
            elif not cert.ok:
                at = 0.5
            out[i] = Checked(curves[i], bool(cert.ok), float(cert.min_clearance) - polys[i][2], at, need,
                             cert.reason)
    return [c for c in out if c is not None]


def into_region(curve: Curve, problem: LegProblem) -> Curve:
    """The curve with its control points projected into the flight region (bounds, ceiling).

    A B-spline lies in the convex hull of its control points, so with every control point in the
    (convex) region the whole curve is: the exact region check. Smoothing moves points by at most the
    few millimetres a fit can overshoot the ground or a face; clearance is certified afterwards.
    """
    lo, hi = _region(problem)
    ctrl = curve.control_points
    inside = np.clip(ctrl, lo, hi)
    if np.array_equal(inside, ctrl):
        return curve
    return Curve(BSpline(curve.spline.t, inside, curve.degree), curve.corners)


def _region(problem: LegProblem) -> tuple[FloatArray, FloatArray]:
    lo = np.full(3, -np.inf) if problem.bounds is None else np.asarray(problem.bounds[0], dtype=np.float64)
    hi = np.full(3, np.inf) if problem.bounds is None else np.asarray(problem.bounds[1], dtype=np.float64).copy()
    if problem.ceiling is not None:
        hi[2] = min(hi[2], problem.ceiling)
    return lo, hi


def repair(smoother: Smoother, problem: LegProblem, first: Checked) -> tuple[Checked, int]:
    """Repair rounds until certified or out of attempts; the last verdict and the rounds used."""
    result, failures = first, []
    rounds = 0
    while not result.ok and rounds < REPAIR_ATTEMPTS:
        assert result.failure_xi is not None
        failures.append(result.failure_xi)
        rounds += 1
        result = check(into_region(smoother.repair(problem, result.curve, failures), problem), problem)
    return result, rounds


def _fillet_chain(p: FloatArray, trims: FloatArray) -> Curve:
    """The polyline with a cubic fillet at each interior vertex (trim 0: a sharp corner, a stop)."""
    pieces: list[FloatArray] = []
    corners: list[int] = []
    cursor = p[0]
    for k in range(1, len(p) - 1):
        u_in = (p[k] - p[k - 1]) / np.linalg.norm(p[k] - p[k - 1])
        u_out = (p[k + 1] - p[k]) / np.linalg.norm(p[k + 1] - p[k])
        a, b = p[k] - trims[k] * u_in, p[k] + trims[k] * u_out
        pieces.append(np.array([cursor, cursor + (a - cursor) / 3, cursor + 2 * (a - cursor) / 3, a]))
        if trims[k] > 0:
            pieces.append(np.array([a, a + 2 * (p[k] - a) / 3, b + 2 * (p[k] - b) / 3, b]))
        else:
            corners.append(len(pieces))
        cursor = b
    end = p[-1]
    pieces.append(np.array([cursor, cursor + (end - cursor) / 3, cursor + 2 * (end - cursor) / 3, end]))
    curve = Curve.from_bezier_pieces(pieces)
    if corners:
        knots = np.unique(curve.spline.t)
        curve = Curve(curve.spline, knots[np.asarray(corners)])
    return curve


def rounded_corners(problem: LegProblem) -> Checked | None:
    """The raw polyline with fillets, each shrunk until the whole leg certifies (None: none does)."""
    p = dedupe(problem.raw)
    if len(p) < 3:
        return None
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    trims = np.zeros(len(p))
    trims[1:-1] = 0.45 * np.minimum(seg[:-1], seg[1:])
    for _ in range(FILLET_SHRINK_ROUNDS):
        result = check(_fillet_chain(p, trims), problem)
        if result.ok:
            return result
        assert result.failure_xi is not None
        # the failing fillet is the corner nearest the failure (in chord-length parameter)
        xi_v = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
        k = 1 + int(np.argmin(np.abs(xi_v[1:-1] - result.failure_xi)))
        trims[k] = trims[k] / 3.0 if trims[k] > 0.2 else 0.0
    return None


def raw_with_stops(problem: LegProblem) -> Checked:
    """The raw polyline flown as is; it must certify (stage 1's guarantee), else this is an error."""
    result = check(Curve.from_polyline(problem.raw), problem)
    if not result.ok:
        raise ValueError(
            f"raw path from {problem.raw[0].tolist()} to {problem.raw[-1].tolist()} fails certification at "
            f"margin {problem.margin} ({result.reason}); stage 1 must only store certified paths"
        )
    return result
