"""The obstacles as a python-fcl scene: certification's second opinion, owned by one ``World``.

The scene is built lazily from the raw obstacles (boxes, cylinders, prisms as closed meshes, meshes)
into one AABB-tree manager; ``capsule_hits`` asks, per segment, whether a capsule around it touches
any obstacle.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from planner.model import BoxObstacle, CylinderObstacle, MeshObstacle, Obstacle, PrismObstacle

FloatArray = NDArray[np.float64]


class FclScene:
    """The obstacles in one fcl ``DynamicAABBTreeCollisionManager`` (None when there are none)."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        import fcl

        self._objects = [_fcl_object(ob) for ob in obstacles]  # kept alive with the manager
        self.manager: Any = None
        if self._objects:
            self.manager = fcl.DynamicAABBTreeCollisionManager()
            self.manager.registerObjects(self._objects)
            self.manager.setup()

    def capsule_hits(self, a: FloatArray, b: FloatArray, radius: float) -> NDArray[np.bool_]:
        """Per segment a[i] -> b[i]: does a capsule of ``radius`` around it touch any obstacle?"""
        import fcl

        hits = np.zeros(len(a), dtype=bool)
        if self.manager is None:
            return hits
        request = fcl.CollisionRequest()
        for i in range(len(a)):
            data = fcl.CollisionData(request=request)
            self.manager.collide(_capsule(a[i], b[i], max(radius, 1e-9)), data, fcl.defaultCollisionCallback)
            hits[i] = data.result.is_collision
        return hits


def _fcl_object(ob: Obstacle) -> Any:
    import fcl

    if isinstance(ob, BoxObstacle):
        lo, hi = np.asarray(ob.min), np.asarray(ob.max)
        return fcl.CollisionObject(fcl.Box(*(hi - lo)), fcl.Transform((lo + hi) / 2.0))
    if isinstance(ob, CylinderObstacle):
        centre = np.array([ob.center[0], ob.center[1], (ob.z_min + ob.z_max) / 2.0])
        return fcl.CollisionObject(fcl.Cylinder(ob.radius, ob.z_max - ob.z_min), fcl.Transform(centre))
    if isinstance(ob, PrismObstacle):
        v, f = prism_mesh(np.asarray(ob.polygon, dtype=np.float64), ob.z_min, ob.z_max)
        return fcl.CollisionObject(_bvh(v, f), fcl.Transform())
    assert isinstance(ob, MeshObstacle)
    v = np.asarray(ob.vertices, dtype=np.float64)
    return fcl.CollisionObject(_bvh(v, np.asarray(ob.faces, dtype=np.int64)), fcl.Transform())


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
