"""Certification: the exact check every path and trajectory the product outputs must pass.

A polyline is certified when every vertex lies in the flight region and under the ceiling (both
convex, so the segments do too) and every segment keeps at least ``margin`` from every obstacle.
Clearance is checked twice: analytically (``World.segment_clearance``) and by python-fcl, as a
collision test of a capsule of radius ``margin`` around each segment against the raw obstacles.
The stricter answer wins: a polyline passes only if both agree it is safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import NDArray

from planner.model import BoxObstacle, CylinderObstacle, MeshObstacle, PrismObstacle

if TYPE_CHECKING:
    from planner.world.world import World

FloatArray = NDArray[np.float64]

_TOL = 1e-9  # bounds / ceiling slack for round-off, metres


@dataclass(frozen=True)
class Certification:
    """The verdict on one polyline: ``index`` is the offending segment (or vertex for bounds)."""

    ok: bool
    min_clearance: float
    reason: str | None = None
    index: int | None = None


def certify_polylines(
    world: World, polylines: list[FloatArray], margin: float, ceiling: float | None = None, exact: bool = True
) -> list[Certification]:
    """Certify many polylines in one vectorised analytic pass plus the fcl second opinion.

    With ``exact=False`` the verdicts are the same but a passing polyline's ``min_clearance`` is only
    the certified lower bound ``margin`` (the search stops as soon as a segment is proven safe).
    """
    shaped: list[FloatArray | None] = []
    verdict: list[Certification | None] = []
    for line in polylines:
        p = np.asarray(line, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
            verdict.append(
                Certification(False, -math.inf, f"polyline must be (k>=2, 3), got {p.shape}", None)
            )
            shaped.append(None)
        elif not np.all(np.isfinite(p)):
            verdict.append(Certification(False, -math.inf, "polyline has non-finite coordinates", None))
            shaped.append(None)
        else:
            verdict.append(None)
            shaped.append(p)
    starts = [p[:-1] for p in shaped if p is not None]
    ends = [p[1:] for p in shaped if p is not None]
    if starts:
        a, b = np.concatenate(starts), np.concatenate(ends)
        if exact:
            clear, owner = world.segment_clearance_with_owner(a, b)
        else:
            safe = world.segment_is_clear(a, b, margin)
            clear = np.full(len(a), float(margin))
            owner = np.full(len(a), -1, dtype=np.int64)
            if not np.all(safe):
                clear[~safe], owner[~safe] = world.segment_clearance_with_owner(a[~safe], b[~safe])
    else:
        a = b = clear = np.zeros((0, 3))
        owner = np.zeros(0, dtype=np.int64)
    fcl_hits = _fcl_collisions(world, a, b, margin) if len(a) else np.zeros(0, dtype=bool)
    out: list[Certification] = []
    offset = 0
    for line_or_none, v in zip(shaped, verdict, strict=True):
        if line_or_none is None:
            assert v is not None
            out.append(v)
            continue
        k = len(line_or_none) - 1
        c, o, hits = clear[offset : offset + k], owner[offset : offset + k], fcl_hits[offset : offset + k]
        offset += k
        out.append(_judge(world, line_or_none, c, o, hits, margin, ceiling))
    return out


def _judge(
    world: World,
    p: FloatArray,
    clear: FloatArray,
    owner: NDArray[np.int64],
    fcl_hits: NDArray[np.bool_],
    margin: float,
    ceiling: float | None,
) -> Certification:
    worst = int(np.argmin(clear))
    min_c = float(clear[worst])
    outside = np.flatnonzero(~world.inside_bounds(p, _TOL))
    if len(outside):
        i = int(outside[0])
        return Certification(False, min_c, f"vertex {i} {p[i].round(3).tolist()} is outside the bounds", i)
    if ceiling is not None:
        high = np.flatnonzero(p[:, 2] > ceiling + _TOL)
        if len(high):
            i = int(high[0])
            return Certification(
                False, min_c, f"vertex {i} at z={p[i, 2]:.3f} is above the ceiling {ceiling}", i
            )
    if min_c < margin:
        name = world.obstacle_name(int(owner[worst]))
        return Certification(
            False, min_c, f"segment {worst} clears {name} by {min_c:.4f} m < margin {margin} m", worst
        )
    if np.any(fcl_hits):
        i = int(np.flatnonzero(fcl_hits)[0])
        return Certification(False, min_c, f"segment {i}: fcl finds it within the margin {margin} m", i)
    return Certification(True, min_c, None, None)


# ----------------------------------------------------------------------------------------------
# python-fcl second opinion


def _fcl_collisions(world: World, a: FloatArray, b: FloatArray, margin: float) -> NDArray[np.bool_]:
    """Per segment: does a capsule of radius ``margin`` around it touch any obstacle (fcl)?"""
    import fcl

    manager = _fcl_manager(world)
    hits = np.zeros(len(a), dtype=bool)
    if manager is None:
        return hits
    radius = max(margin, 1e-9)
    request = fcl.CollisionRequest()
    for i in range(len(a)):
        obj = _capsule(a[i], b[i], radius)
        data = fcl.CollisionData(request=request)
        manager.collide(obj, data, fcl.defaultCollisionCallback)
        hits[i] = data.result.is_collision
    return hits


def _capsule(a: FloatArray, b: FloatArray, radius: float) -> Any:
    import fcl

    d = b - a
    length = float(np.linalg.norm(d))
    centre = (a + b) / 2.0
    if length < 1e-12:
        return fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform(centre))
    u = d / length
    if u[2] < -1.0 + 1e-12:
        q = np.array([0.0, 1.0, 0.0, 0.0])
    else:
        q = np.array([1.0 + u[2], -u[1], u[0], 0.0])
        q /= np.linalg.norm(q)
    return fcl.CollisionObject(fcl.Capsule(radius, length), fcl.Transform(q, centre))


def _fcl_manager(world: World) -> Any:
    """The obstacles as fcl objects in one AABB-tree manager, built once per world."""
    cached = getattr(world, "_fcl", None)
    if cached is not None:
        return cached[0] if cached is not False else None
    import fcl

    objects = []
    for ob in world.obstacles:
        if isinstance(ob, BoxObstacle):
            lo, hi = np.asarray(ob.min), np.asarray(ob.max)
            objects.append(fcl.CollisionObject(fcl.Box(*(hi - lo)), fcl.Transform((lo + hi) / 2.0)))
        elif isinstance(ob, CylinderObstacle):
            centre = np.array([ob.center[0], ob.center[1], (ob.z_min + ob.z_max) / 2.0])
            objects.append(
                fcl.CollisionObject(fcl.Cylinder(ob.radius, ob.z_max - ob.z_min), fcl.Transform(centre))
            )
        elif isinstance(ob, PrismObstacle):
            v, f = prism_mesh(np.asarray(ob.polygon, dtype=np.float64), ob.z_min, ob.z_max)
            objects.append(fcl.CollisionObject(_bvh(v, f), fcl.Transform()))
        elif isinstance(ob, MeshObstacle):
            v = np.asarray(ob.vertices, dtype=np.float64)
            f = np.asarray(ob.faces, dtype=np.int64)
            objects.append(fcl.CollisionObject(_bvh(v, f), fcl.Transform()))
    if not objects:
        world._fcl = False
        return None
    manager = fcl.DynamicAABBTreeCollisionManager()
    manager.registerObjects(objects)
    manager.setup()
    world._fcl = (manager, objects)  # keep the objects alive with the manager
    return manager


def _bvh(vertices: FloatArray, faces: NDArray[np.int64]) -> Any:
    import fcl

    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(vertices, faces)
    model.endModel()
    return model


def prism_mesh(polygon: FloatArray, z_min: float, z_max: float) -> tuple[FloatArray, NDArray[np.int64]]:
    """A closed triangle mesh of a polygon prism (caps by constrained Delaunay, quads on the sides)."""
    poly = shapely.orient_polygons(shapely.Polygon(polygon))
    ring = np.asarray(poly.exterior.coords)[:-1]
    k = len(ring)
    index = {(float(x), float(y)): i for i, (x, y) in enumerate(ring)}
    caps: list[tuple[int, int, int]] = []
    for tri in shapely.get_parts(shapely.constrained_delaunay_triangles(poly)):
        pts = np.asarray(tri.exterior.coords)[:3]
        caps.append(tuple(index[(float(x), float(y))] for x, y in pts))  # type: ignore[arg-type]
    vertices = np.vstack([np.c_[ring, np.full(k, z_min)], np.c_[ring, np.full(k, z_max)]])
    faces: list[tuple[int, int, int]] = []
    for i, j, m in caps:
        faces.append((i, m, j))
        faces.append((i + k, j + k, m + k))
    for i in range(k):
        j = (i + 1) % k
        faces.append((i, j, j + k))
        faces.append((i, j + k, i + k))
    return vertices, np.asarray(faces, dtype=np.int64)
