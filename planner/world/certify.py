"""Certification: the exact check every path and trajectory the product outputs must pass.

A polyline is certified when every vertex lies in the flight region and under the ceiling (both
convex, so the segments do too) and every segment keeps at least ``margin`` from every obstacle.
Clearance is checked twice: analytically (``segment_clearance``) and by python-fcl (the world's
``FclScene``), as a collision test of a capsule of radius ``margin`` around each segment against the
raw obstacles. The stricter answer wins: a polyline passes only if both agree it is safe.

``certify(world, polyline)`` is a function of the world and the polyline (the margin defaults to the
world's); it reads the world through ``ClearanceWorld`` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]

_TOL = 1e-9  # bounds / ceiling slack for round-off, metres


@dataclass(frozen=True)
class Certification:
    """The verdict on one polyline: ``index`` is the offending segment (or vertex for bounds)."""

    ok: bool
    min_clearance: float
    reason: str | None = None
    index: int | None = None


def certify(
    world: ClearanceWorld, polyline: FloatArray, margin: float | None = None, ceiling: float | None = None
) -> Certification:
    """Exact check that the polyline keeps ``margin`` (default: the world's), stays in bounds and under
    ``ceiling``."""
    return certify_many(world, [np.asarray(polyline, dtype=np.float64)], margin, ceiling)[0]


def certify_many(
    world: ClearanceWorld,
    polylines: list[FloatArray],
    margin: float | None = None,
    ceiling: float | None = None,
    exact: bool = True,
) -> list[Certification]:
    """Certify many polylines in one vectorised analytic pass plus the fcl second opinion.

    With ``exact=False`` the verdicts are the same but a passing polyline's ``min_clearance`` is only
    the certified lower bound ``margin`` (the search stops as soon as a segment is proven safe).
    """
    margin = world.margin if margin is None else margin
    shaped = [_shaped(line) for line in polylines]
    lines = [p for p in shaped if not isinstance(p, Certification)]
    if lines:
        a, b = np.concatenate([p[:-1] for p in lines]), np.concatenate([p[1:] for p in lines])
        clear, owner = _segment_clearance(world, a, b, margin, exact)
    else:
        a = b = clear = np.zeros((0, 3))
        owner = np.zeros(0, dtype=np.int64)
    fcl_hits = world.scene.capsule_hits(a, b, margin) if len(a) else np.zeros(0, dtype=bool)
    out: list[Certification] = []
    offset = 0
    for p in shaped:
        if isinstance(p, Certification):
            out.append(p)
            continue
        k = len(p) - 1
        c, o, hits = clear[offset : offset + k], owner[offset : offset + k], fcl_hits[offset : offset + k]
        offset += k
        out.append(_judge(world, p, c, o, hits, margin, ceiling))
    return out


def _shaped(line: FloatArray) -> FloatArray | Certification:
    """The polyline as a (k >= 2, 3) finite array, or the failed verdict saying why it is not one."""
    p = np.asarray(line, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        return Certification(False, -math.inf, f"polyline must be (k>=2, 3), got {p.shape}", None)
    if not np.all(np.isfinite(p)):
        return Certification(False, -math.inf, "polyline has non-finite coordinates", None)
    return p


def _segment_clearance(
    world: ClearanceWorld, a: FloatArray, b: FloatArray, margin: float, exact: bool
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Each segment's clearance and nearest obstacle; not ``exact``: ``margin`` for a segment proven safe."""
    if exact:
        return world.segment_clearance_with_owner(a, b)
    safe = world.segment_is_clear(a, b, margin)
    clear = np.full(len(a), float(margin))
    owner = np.full(len(a), -1, dtype=np.int64)
    if not np.all(safe):
        clear[~safe], owner[~safe] = world.segment_clearance_with_owner(a[~safe], b[~safe])
    return clear, owner


def _judge(
    world: ClearanceWorld, p: FloatArray, clear: FloatArray, owner: NDArray[np.int64], fcl_hits: NDArray[np.bool_],
    margin: float, ceiling: float | None,
) -> Certification:
    """One polyline's verdict from its segments' clearances, nearest obstacles and fcl hits."""
    worst = int(np.argmin(clear))
    min_c = float(clear[worst])
    vertex = _vertex_problem(world, p, ceiling)
    if vertex is not None:
        return Certification(False, min_c, vertex[1], vertex[0])
    if min_c < margin:
        name = world.obstacle_name(int(owner[worst]))
        return Certification(
            False, min_c, f"segment {worst} clears {name} by {min_c:.4f} m < margin {margin} m", worst
        )
    if np.any(fcl_hits):
        i = int(np.flatnonzero(fcl_hits)[0])
        return Certification(False, min_c, f"segment {i}: fcl finds it within the margin {margin} m", i)
    return Certification(True, min_c, None, None)


def _vertex_problem(world: ClearanceWorld, p: FloatArray, ceiling: float | None) -> tuple[int, str] | None:
    """The first vertex outside the bounds, else the first above the ceiling, and why (None: all fine)."""
    outside = np.flatnonzero(~world.inside_bounds(p, _TOL))
    if len(outside):
        i = int(outside[0])
        return i, f"vertex {i} {p[i].round(3).tolist()} is outside the bounds"
    if ceiling is not None:
        high = np.flatnonzero(p[:, 2] > ceiling + _TOL)
        if len(high):
            i = int(high[0])
            return i, f"vertex {i} at z={p[i, 2]:.3f} is above the ceiling {ceiling}"
    return None
