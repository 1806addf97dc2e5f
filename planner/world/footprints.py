"""Prism footprints as shapely polygons, built for all of a mission's obstacles in one vectorised pass.

Validation (is each footprint simple, with an area?) and ``World.from_geometry`` (each prism's
oriented footprint) read the same polygons: a 5,000-footprint city district builds them once, with
shapely 2's array functions, instead of a ``Polygon`` per obstacle in each of the two.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from planner.model import Obstacle, PrismObstacle

_FLAT = 1e-6  # m^2: a footprint (or its convex hull) with less area than this has none


@dataclass(frozen=True)
class Footprints:
    """Per obstacle (aligned with the obstacles given): the prism's footprint polygon, None for the others.

    ``simple``: the ring does not cross itself; ``flat``: fewer than 3 distinct vertices or a hull
    without area; ``valid``: a simple polygon with positive area (what ``World`` accepts);
    ``oriented``: the valid ones counter-clockwise.
    """

    polygons: NDArray[np.object_]
    simple: NDArray[np.bool_]
    flat: NDArray[np.bool_]
    area: NDArray[np.float64]
    valid: NDArray[np.bool_]
    oriented: NDArray[np.object_]

    def __len__(self) -> int:
        return len(self.polygons)

    def take(self, rows: Sequence[int]) -> Footprints:
        """The footprints of the obstacles ``rows`` (in that order)."""
        i = np.asarray(rows, dtype=np.int64)
        return Footprints(self.polygons[i], self.simple[i], self.flat[i], self.area[i], self.valid[i],
                          self.oriented[i])

    def is_prism(self, k: int) -> bool:
        return self.polygons[k] is not None

    def degenerate(self, k: int) -> bool:
        """A prism's footprint without area (flat, or simple with too little area)."""
        return bool(self.flat[k] or (self.simple[k] and self.area[k] < _FLAT))

    def crossing(self, k: int) -> bool:
        """A prism's footprint whose ring crosses itself (checked only where it is not flat)."""
        return bool(not self.flat[k] and not self.simple[k])


def prism_footprints(obstacles: Sequence[Obstacle]) -> Footprints:
    """The footprints of the prisms among ``obstacles``, every polygon built by one call."""
    n = len(obstacles)
    rows = [k for k, o in enumerate(obstacles) if isinstance(o, PrismObstacle)]
    vertices = [o.polygon for o in obstacles if isinstance(o, PrismObstacle)]
    polygons = np.full(n, None, dtype=object)
    simple = np.ones(n, dtype=bool)
    flat = np.zeros(n, dtype=bool)
    area = np.zeros(n)
    valid = np.zeros(n, dtype=bool)
    oriented = np.full(n, None, dtype=object)
    if rows:
        counts = np.asarray([len(v) for v in vertices])
        coords = np.asarray([p for v in vertices for p in v], dtype=np.float64).reshape(-1, 2)
        rings = shapely.linearrings(coords, indices=np.repeat(np.arange(len(rows)), counts))
        polys = shapely.polygons(rings)
        polygons[rows] = polys
        simple[rows] = shapely.is_simple(rings)
        area[rows] = shapely.area(polys)
        distinct = np.asarray([len(set(v)) for v in vertices])
        flat[rows] = (distinct < 3) | (shapely.area(shapely.convex_hull(polys)) < _FLAT)
        ok = shapely.is_valid(polys) & (area[rows] > 0.0)
        valid[rows] = ok
        good = np.asarray(rows)[ok]
        oriented[good] = shapely.orient_polygons(polys[ok])
    return Footprints(polygons, simple, flat, area, valid, oriented)


def footprint(prints: Footprints, k: int, where: str) -> Polygon:
    """Obstacle ``k``'s oriented footprint, or ``ValueError`` naming it (``where``) and why not."""
    poly = prints.oriented[k]
    if poly is None:
        why = shapely.is_valid_reason(prints.polygons[k])
        raise ValueError(f"{where}.polygon: not a simple polygon with positive area ({why})")
    assert isinstance(poly, Polygon)
    return poly
