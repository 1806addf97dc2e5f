"""The obstacle world: exact signed clearance of points and segments to the static obstacles.

The safety margin is a distance: a point is unsafe when ``clearance(p) < margin``, which is the exact
Minkowski inflation of every obstacle by the margin (rounded edges, not a scaled box), so the
admissible free space Omega_f of eq. 1 is ``{p in bounds : clearance(p) >= margin}``.

Point queries are exact per primitive (boxes and polygon prisms by the extrusion of the footprint's
signed distance, cylinders likewise, closed meshes by triangle distance and the winding-number sign).
Segment queries minimise over convex pieces (convex prisms, cylinders, mesh triangles), where the
distance along a segment is a convex function of the parameter, so a golden-section search is exact
to ``tolerance`` metres.
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from planner.model import Bounds, BoxObstacle, CylinderObstacle, MeshObstacle, Mission, Obstacle, PrismObstacle
from planner.world import kernels
from planner.world.scene import FclScene

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_CHUNK = 4_000_000  # elements per dense numpy block, to bound memory
INDEXED_POINT_QUERIES = 64  # obstacles from which point queries go through the 2D index (exact either way)


@dataclass(frozen=True)
class Solid:
    """One obstacle as the roadmap sees it: a vertical extrusion of a footprint (meshes: their hull)."""

    name: str
    kind: str
    footprint: Polygon
    z_min: float
    z_max: float


def _padded_edges(rings: list[FloatArray]) -> tuple[FloatArray, FloatArray]:
    """Edge arrays (K, E, 2) of closed rings (each (k, 2), not repeating the first vertex)."""
    width = max(len(r) for r in rings)
    a = np.empty((len(rings), width, 2))
    b = np.empty((len(rings), width, 2))
    for i, ring in enumerate(rings):
        k = len(ring)
        a[i, :k] = ring
        b[i, :k] = np.roll(ring, -1, axis=0)
        a[i, k:] = ring[0]
        b[i, k:] = ring[0]
    return a, b


def _prism_arrays(
    rings: list[FloatArray], z: list[tuple[float, float]]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Padded edges (K, E, 2) twice, and the mid height and half height (K,) of K prisms."""
    a, b = _padded_edges(rings) if rings else (np.zeros((0, 1, 2)), np.zeros((0, 1, 2)))
    zz = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    return a, b, zz.mean(axis=1), (zz[:, 1] - zz[:, 0]) / 2.0


def _ring(poly: Polygon) -> FloatArray:
    return np.asarray(poly.exterior.coords, dtype=np.float64)[:-1]


def _convex_pieces(poly: Polygon) -> list[Polygon]:
    """A non-convex footprint as convex pieces (constrained Delaunay triangles); a convex one as itself."""
    if poly.area >= poly.convex_hull.area * (1.0 - 1e-12):
        return [poly]
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(poly))
    return [t for t in tris if t.area > 0.0]


def _footprint(vertices: list[tuple[float, float]], where: str) -> Polygon:
    poly = Polygon(vertices)
    if not poly.is_valid or poly.area <= 0.0:
        raise ValueError(f"{where}.polygon: not a simple polygon with positive area ({shapely.is_valid_reason(poly)})")
    oriented: Polygon = shapely.orient_polygons(poly)
    return oriented


class World:
    """Static obstacles, the flight region and the safety margin of one mission; immutable once built.

    Build it once per plan with ``from_geometry`` (or ``from_mission``) and pass it down: validation,
    stage 1 and its workers (a world pickles as its geometry and is rebuilt once per process), stage 3
    and the mission builder all query the same one.
    """

    def __init__(
        self,
        bounds: Bounds,
        margin: float,
        solids: list[Solid],
        prism_rings: list[FloatArray],
        prism_z: list[tuple[float, float]],
        prism_owner: list[int],
        cylinders: list[tuple[float, float, float, float, float, int]],
        meshes: list[tuple[FloatArray, int]],
        fingerprint: str,
        obstacles: Sequence[Obstacle] = (),
    ) -> None:
        self.bounds = bounds
        self.margin = float(margin)
        self.bounds_min = np.asarray(bounds.min, dtype=np.float64)
        self.bounds_max = np.asarray(bounds.max, dtype=np.float64)
        self.solids = solids
        self.fingerprint = fingerprint
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        self._meshes = meshes
        # Exact point queries, one entry per prism / box obstacle.
        self._pa, self._pb, self._p_mid, self._p_half = _prism_arrays(prism_rings, prism_z)
        self._p_owner = np.asarray(prism_owner, dtype=np.int64)
        cyl = np.asarray(cylinders, dtype=np.float64).reshape(-1, 6)
        self._c_center, self._c_radius = cyl[:, :2], cyl[:, 2]
        self._c_mid, self._c_half = (cyl[:, 3] + cyl[:, 4]) / 2.0, (cyl[:, 4] - cyl[:, 3]) / 2.0
        self._c_owner = cyl[:, 5].astype(np.int64)
        # Convex pieces and their index serve segment queries only: built on the first one (a validator
        # asking about points in a 5,000-footprint city never pays for them).
        self._pending_pieces: tuple[list[FloatArray], list[tuple[float, float]], list[int]] | None = (
            prism_rings, prism_z, prism_owner)
        self._pieces_lock = threading.Lock()
        self._tri = np.concatenate([t for t, _ in meshes]) if meshes else np.zeros((0, 3, 3))
        self._scene: FclScene | None = None
        self._index_obstacles()

    def _ensure_pieces(self) -> None:
        """Build the segment index on first use, once, even when threads share the world (an upload's)."""
        if self._pending_pieces is None:
            return
        with self._pieces_lock:
            if self._pending_pieces is not None:
                rings, pz, owner = self._pending_pieces
                self._build_pieces(rings, pz, owner)
                self._pending_pieces = None

    # ------------------------------------------------------------------------------------------
    # Construction

    @classmethod
    def from_mission(cls, mission: Mission) -> World:
        """The world of a mission: its bounds, safety margin and obstacles."""
        return cls.from_geometry(mission.bounds, mission.safety_margin, mission.obstacles)

    @classmethod
    def from_geometry(cls, bounds: Bounds, margin: float, obstacles: Sequence[Obstacle]) -> World:
        """The world of a flight region, a safety margin and obstacles (``ValueError`` naming a bad one)."""
        solids: list[Solid] = []
        rings: list[FloatArray] = []
        pz: list[tuple[float, float]] = []
        owner: list[int] = []
        cylinders: list[tuple[float, float, float, float, float, int]] = []
        meshes: list[tuple[FloatArray, int]] = []
        for k, ob in enumerate(obstacles):
            where = f"obstacles[{k}]"
            name = ob.id or where
            if isinstance(ob, BoxObstacle):
                x0, y0, z0 = ob.min
                x1, y1, z1 = ob.max
                poly = shapely.box(x0, y0, x1, y1, ccw=True)
                rings.append(_ring(poly))
                pz.append((z0, z1))
                owner.append(k)
                solids.append(Solid(name, "box", poly, z0, z1))
            elif isinstance(ob, PrismObstacle):
                poly = _footprint(list(ob.polygon), where)
                rings.append(_ring(poly))
                pz.append((ob.z_min, ob.z_max))
                owner.append(k)
                solids.append(Solid(name, "prism", poly, ob.z_min, ob.z_max))
            elif isinstance(ob, CylinderObstacle):
                cx, cy = ob.center
                cylinders.append((cx, cy, ob.radius, ob.z_min, ob.z_max, k))
                # The roadmap's footprint must contain the disc: a circumscribed 32-gon.
                circ = shapely.Point(cx, cy).buffer(ob.radius / math.cos(math.pi / 32), quad_segs=8)
                solids.append(Solid(name, "cylinder", circ, ob.z_min, ob.z_max))
            elif isinstance(ob, MeshObstacle):
                tri = _mesh_triangles(ob, where)
                meshes.append((tri, k))
                hull = shapely.MultiPoint(tri.reshape(-1, 3)[:, :2]).convex_hull
                if not isinstance(hull, Polygon):
                    hull = hull.buffer(1e-3)
                solids.append(Solid(name, "mesh", hull, float(tri[..., 2].min()), float(tri[..., 2].max())))
        payload = json.dumps(
            {
                "bounds": bounds.model_dump(mode="json"),
                "obstacles": [o.model_dump(mode="json", exclude={"id"}) for o in obstacles],
            },
            sort_keys=True,
        )
        fingerprint = hashlib.sha256(payload.encode()).hexdigest()[:32]
        return cls(bounds, margin, solids, rings, pz, owner, cylinders, meshes, fingerprint, obstacles)

    def restricted_to(self, kept: Sequence[int]) -> World:
        """The world of the obstacles ``kept`` only (same region and margin): a planning corridor."""
        return World.from_geometry(self.bounds, self.margin, [self.obstacles[k] for k in kept])

    def __reduce__(self) -> tuple[object, tuple[Bounds, float, tuple[Obstacle, ...], str]]:
        """A world travels to a worker as its geometry and is rebuilt there once per process."""
        return _rebuilt, (self.bounds, self.margin, self.obstacles, self.fingerprint)

    def _build_pieces(self, rings: list[FloatArray], pz: list[tuple[float, float]], owner: list[int]) -> None:
        """Convex pieces for segment queries and their 2D index (axis-aligned boxes in an STRtree)."""
        piece_rings: list[FloatArray] = []
        z: list[tuple[float, float]] = []
        piece_owner: list[int] = []
        boxes: list[tuple[float, float, float, float]] = []
        for ring, zr, k in zip(rings, pz, owner, strict=True):
            for piece in _convex_pieces(Polygon(ring)):
                piece_rings.append(_ring(shapely.orient_polygons(piece)))
                z.append(zr)
                piece_owner.append(k)
                boxes.append(piece.bounds)
        self._n_prism_pieces = len(piece_rings)
        self._qa, self._qb, self._q_mid, self._q_half = _prism_arrays(piece_rings, z)
        qz = np.asarray(z, dtype=np.float64).reshape(-1, 2)
        zlo = [*qz[:, 0]]
        zhi = [*qz[:, 1]]
        kinds = [0] * len(piece_rings)
        local = list(range(len(piece_rings)))
        owners = list(piece_owner)
        for i in range(len(self._c_radius)):
            cx, cy = self._c_center[i]
            r = self._c_radius[i]
            boxes.append((cx - r, cy - r, cx + r, cy + r))
            zlo.append(self._c_mid[i] - self._c_half[i])
            zhi.append(self._c_mid[i] + self._c_half[i])
            kinds.append(1)
            local.append(i)
            owners.append(int(self._c_owner[i]))
        tri_list = [t for t, _ in self._meshes]
        self._tri = np.concatenate(tri_list) if tri_list else np.zeros((0, 3, 3))
        offset = 0
        for tri, k in self._meshes:
            for j in range(len(tri)):
                lo, hi = tri[j].min(axis=0), tri[j].max(axis=0)
                boxes.append((lo[0], lo[1], hi[0], hi[1]))
                zlo.append(lo[2])
                zhi.append(hi[2])
                kinds.append(2)
                local.append(offset + j)
                owners.append(k)
            offset += len(tri)
        self._piece_kind = np.asarray(kinds, dtype=np.int64)
        self._piece_local = np.asarray(local, dtype=np.int64)
        self._piece_owner = np.asarray(owners, dtype=np.int64)
        xy = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        self._piece_lo = np.column_stack([xy[:, 0], xy[:, 1], np.asarray(zlo, dtype=np.float64)])
        self._piece_hi = np.column_stack([xy[:, 2], xy[:, 3], np.asarray(zhi, dtype=np.float64)])
        pad = 1e-6
        geoms = [shapely.box(x0 - pad, y0 - pad, x1 + pad, y1 + pad) for x0, y0, x1, y1 in boxes]
        self._tree = shapely.STRtree(geoms) if geoms else None

    # ------------------------------------------------------------------------------------------
    # Point queries

    @property
    def n_obstacles(self) -> int:
        return len(self.solids)

    def clearance(self, points: FloatArray) -> FloatArray:
        """Exact signed distance (n,) from each point (n, 3) to the nearest obstacle (negative inside)."""
        return self.clearance_with_owner(points)[0]

    def _index_obstacles(self) -> None:
        """A 2D index of whole obstacles for point queries in big worlds (city districts)."""
        n = len(self.solids)
        self._obs_kind = np.full(n, -1, dtype=np.int64)
        self._obs_local = np.full(n, -1, dtype=np.int64)
        self._obs_kind[self._p_owner] = 0
        self._obs_local[self._p_owner] = np.arange(len(self._p_owner))
        self._obs_kind[self._c_owner] = 1
        self._obs_local[self._c_owner] = np.arange(len(self._c_owner))
        for m, (_, k) in enumerate(self._meshes):
            self._obs_kind[k] = 2
            self._obs_local[k] = m
        indexed = n >= INDEXED_POINT_QUERIES and bool(np.all(self._obs_kind >= 0))
        self._obs_tree = shapely.STRtree([sd.footprint for sd in self.solids]) if indexed else None

    def clearance_with_owner(self, points: FloatArray) -> tuple[FloatArray, IntArray]:
        """Clearance (n,) and the index in ``mission.obstacles`` of the nearest obstacle (-1: none)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self._obs_tree is not None and len(p):
            return self._clearance_indexed(p)
        best = np.full(len(p), np.inf)
        who = np.full(len(p), -1, dtype=np.int64)
        if len(self._pa):
            step = max(1, _CHUNK // (len(self._pa) * self._pa.shape[1]))
            for s in range(0, len(p), step):
                q = p[s : s + step, None, :]
                d = kernels.prism_sdf(q, self._pa, self._pb, self._p_mid, self._p_half)
                self._keep_min(best, who, s, d, self._p_owner)
        if len(self._c_radius):
            step = max(1, _CHUNK // len(self._c_radius))
            for s in range(0, len(p), step):
                q = p[s : s + step, None, :]
                d = kernels.cylinder_sdf(q, self._c_center, self._c_radius, self._c_mid, self._c_half)
                self._keep_min(best, who, s, d, self._c_owner)
        for tri, k in self._meshes:
            d = self._mesh_sdf(p, tri)
            closer = d < best
            best[closer] = d[closer]
            who[closer] = k
        return best, who

    def _clearance_indexed(self, p: FloatArray) -> tuple[FloatArray, IntArray]:
        """``clearance_with_owner`` through the 2D index, exactly: a footprint's 2D distance is a lower
        bound of the obstacle's 3D distance (footprints of cylinders and meshes contain their
        shadows), so once the nearest footprint's exact distance U is known only footprints within
        max(U, 0) can come closer."""
        assert self._obs_tree is not None
        geoms = shapely.points(p[:, :2])
        best = np.full(len(p), np.inf)
        who = np.full(len(p), -1, dtype=np.int64)
        si, oj = self._obs_tree.query_nearest(geoms)
        self._pair_min(p, si, oj, best, who)
        radius = np.maximum(best, 0.0) + 1e-9
        si, oj = self._obs_tree.query(geoms, predicate="dwithin", distance=radius)
        self._pair_min(p, si, oj, best, who)
        return best, who

    def _pair_min(self, p: FloatArray, si: IntArray, oj: IntArray, best: FloatArray, who: IntArray) -> None:
        """best[i] = min(best[i], sdf(p[i], obstacle j)) over the (point i, obstacle j) pairs given."""
        if len(si) == 0:
            return
        d = np.empty(len(si))
        kind, loc = self._obs_kind[oj], self._obs_local[oj]
        rows_all = np.flatnonzero(kind == 0)
        step = max(1, _CHUNK // (self._pa.shape[1] * 8))
        for s in range(0, len(rows_all), step):
            rows = rows_all[s : s + step]
            j = loc[rows]
            d[rows] = kernels.prism_sdf(p[si[rows]], self._pa[j], self._pb[j], self._p_mid[j], self._p_half[j])
        m = kind == 1
        if np.any(m):
            j = loc[m]
            d[m] = kernels.cylinder_sdf(
                p[si[m]], self._c_center[j], self._c_radius[j], self._c_mid[j], self._c_half[j]
            )
        m = kind == 2
        for mesh in np.unique(loc[m]) if np.any(m) else []:
            rows = np.flatnonzero(m & (loc == mesh))
            d[rows] = self._mesh_sdf(p[si[rows]], self._meshes[int(mesh)][0])
        order = np.lexsort((d, si))
        si_o, d_o, oj_o = si[order], d[order], oj[order]
        first = np.unique(si_o, return_index=True)[1]
        rows_i, vals, owners = si_o[first], d_o[first], oj_o[first]
        better = vals < best[rows_i]
        best[rows_i[better]] = vals[better]
        who[rows_i[better]] = owners[better]

    @staticmethod
    def _keep_min(best: FloatArray, who: IntArray, start: int, d: FloatArray, owner: IntArray) -> None:
        j = np.argmin(d, axis=1)
        v = d[np.arange(len(d)), j]
        sl = slice(start, start + len(d))
        closer = v < best[sl]
        best[sl] = np.where(closer, v, best[sl])
        who[sl] = np.where(closer, owner[j], who[sl])

    @staticmethod
    def _mesh_sdf(p: FloatArray, tri: FloatArray) -> FloatArray:
        out = np.empty(len(p))
        step = max(1, _CHUNK // (len(tri) * 9))
        for s in range(0, len(p), step):
            q = p[s : s + step]
            dist = kernels.triangle_distance(q[:, None, :], tri[None, :, :, :]).min(axis=1)
            inside = np.abs(kernels.winding_number(q, tri)) > 0.5
            out[s : s + step] = np.where(inside, -dist, dist)
        return out

    def inside_bounds(self, points: FloatArray, tol: float = 1e-9) -> NDArray[np.bool_]:
        """Whether each point (n, 3) lies in the flight region (the bounds box)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ok: NDArray[np.bool_] = np.all((p >= self.bounds_min - tol) & (p <= self.bounds_max + tol), axis=1)
        return ok

    # ------------------------------------------------------------------------------------------
    # Segment queries

    def segment_clearance(
        self, a: FloatArray, b: FloatArray, cap: float = math.inf, tolerance: float = 1e-6
    ) -> FloatArray:
        """Minimum clearance (n,) along each segment a[i] -> b[i] (n, 3), exact to ``tolerance`` m.

        Values at or above ``cap`` are returned as ``cap``: a finite cap (e.g. margin + risk distance)
        lets the search skip every obstacle farther than that, which is much faster. Where a segment
        enters an obstacle the value is <= 0 (for a non-convex prism the depth may be under-reported).
        """
        return self.segment_clearance_with_owner(a, b, cap, tolerance)[0]

    def segment_clearance_with_owner(
        self, a: FloatArray, b: FloatArray, cap: float = math.inf, tolerance: float = 1e-6
    ) -> tuple[FloatArray, IntArray]:
        """As ``segment_clearance``, plus the index of the obstacle that sets it (-1: none within cap)."""
        d, who = self._segment_min(a, b, cap, tolerance, None)
        # A segment found within ``tolerance`` of a surface touches or crosses it (a mesh crossed with
        # both ends outside comes back as a tiny positive distance): never report that as clear.
        return np.where(d < tolerance, np.minimum(d, 0.0), d), who

    def segment_is_clear(
        self, a: FloatArray, b: FloatArray, clearance: float | FloatArray, resolution: float = 1e-7
    ) -> NDArray[np.bool_]:
        """Whether each segment keeps at least ``clearance`` (scalar or per segment), stopping early.

        Never true for an unsafe segment; a safe one whose clearance is within ``resolution`` metres of
        the threshold may be reported blocked (the search gives up there), so a coarse resolution is
        a cheap, conservative test.
        """
        need = np.broadcast_to(np.asarray(clearance, dtype=np.float64), (len(np.atleast_2d(a)),))
        d, _ = self._segment_min(a, b, float(need.max(initial=0.0)), max(resolution, 1e-7), need)
        ok: NDArray[np.bool_] = d >= need
        return ok

    def _segment_min(
        self,
        a: FloatArray,
        b: FloatArray,
        cap: float,
        tolerance: float,
        threshold: FloatArray | None,
    ) -> tuple[FloatArray, IntArray]:
        self._ensure_pieces()
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        n = len(a)
        who = np.full(n, -1, dtype=np.int64)
        if self._tree is None or n == 0:
            return np.full(n, cap, dtype=np.float64), who
        if threshold is not None:
            best = threshold.astype(np.float64, copy=True)
        elif math.isinf(cap):
            # An upper bound from the 2D-nearest pieces at both endpoints limits the search radius.
            best = np.full(n, np.inf)
            for end in (a, b):
                si, pj = self._tree.query_nearest(shapely.points(end[:, :2]))
                np.minimum.at(best, si, self._piece_sdf(pj, end[si]))
        else:
            best = np.full(n, cap, dtype=np.float64)
        radius = np.maximum(best, 0.0) + 1e-9
        # Candidates by boxes: the segment's box grown by the radius against the pieces' 2D boxes, then
        # their heights (the 2D index has none, and a DEM's stacked ground layers share footprints: an
        # exact 2D distance test of every layer under a segment cost a valley's roadmap most of its time).
        lo = np.minimum(a, b) - radius[:, None]
        hi = np.maximum(a, b) + radius[:, None]
        si, pj = self._tree.query(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]))
        near_z = (lo[si, 2] <= self._piece_hi[pj, 2]) & (hi[si, 2] >= self._piece_lo[pj, 2])
        si, pj = si[near_z], pj[near_z]
        # Only where the segment passes through the piece's box grown by the radius can it come closer.
        t0, t1 = _slab(a[si], b[si], self._piece_lo[pj] - radius[si, None], self._piece_hi[pj] + radius[si, None])
        keep = t0 <= t1
        si, pj, t0, t1 = si[keep], pj[keep], t0[keep], t1[keep]
        if len(si):
            seg_len = np.linalg.norm(b - a, axis=1)
            span = float(np.max((t1 - t0) * seg_len[si]))
            iters = int(np.clip(math.ceil(math.log(tolerance / max(span, tolerance)) / math.log(_GOLDEN)), 2, 90))
            need = None if threshold is None else threshold[si]
            vals = self._golden(a[si], b[si], pj, seg_len[si], t0, t1, iters, need)
            order = np.argsort(vals, kind="stable")
            si_o, v_o, pj_o = si[order], vals[order], pj[order]
            first = np.unique(si_o, return_index=True)[1]
            rows = si_o[first]
            better = v_o[first] < best[rows]
            best[rows[better]] = v_o[first][better]
            who[rows[better]] = self._piece_owner[pj_o[first][better]]
        if self._meshes:
            self._mesh_endpoint_sign(a, b, best, who)
        return np.minimum(best, cap), who

    def _mesh_endpoint_sign(self, a: FloatArray, b: FloatArray, best: FloatArray, who: IntArray) -> None:
        """Triangle distances are unsigned: a segment starting or ending inside a mesh is negative."""
        for tri, k in self._meshes:
            for end in (a, b):
                d = self._mesh_sdf(end, tri)
                worse = d < best
                best[worse] = d[worse]
                who[worse] = k

    def _piece_sdf(self, piece: IntArray, p: FloatArray) -> FloatArray:
        """Signed distance of points p (m, 3) to pieces (m,) (convex prism, cylinder or triangle)."""
        self._ensure_pieces()
        out = np.empty(len(piece))
        kind = self._piece_kind[piece]
        loc = self._piece_local[piece]
        m = kind == 0
        if np.any(m):
            j = loc[m]
            out[m] = kernels.prism_sdf(p[m], self._qa[j], self._qb[j], self._q_mid[j], self._q_half[j])
        m = kind == 1
        if np.any(m):
            j = loc[m]
            out[m] = kernels.cylinder_sdf(p[m], self._c_center[j], self._c_radius[j], self._c_mid[j], self._c_half[j])
        m = kind == 2
        if np.any(m):
            out[m] = kernels.triangle_distance(p[m], self._tri[loc[m]])
        return out

    def _golden(
        self,
        a: FloatArray,
        b: FloatArray,
        piece: IntArray,
        seg_len: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        iters: int,
        threshold: FloatArray | None,
    ) -> FloatArray:
        """Minimum over t in [lo, hi] of the (convex) piece distance along each segment a + t (b - a)."""
        d = b - a
        m = len(a)
        x1 = hi - _GOLDEN * (hi - lo)
        x2 = lo + _GOLDEN * (hi - lo)
        ts = np.concatenate([lo, hi, x1, x2])
        f = self._piece_sdf(np.tile(piece, 4), np.tile(a, (4, 1)) + ts[:, None] * np.tile(d, (4, 1)))
        f_lo, f_hi, f1, f2 = f[:m], f[m : 2 * m], f[2 * m : 3 * m], f[3 * m :]
        best = np.minimum(np.minimum(f_lo, f_hi), np.minimum(f1, f2))
        active = np.arange(m)
        for _ in range(iters):
            if threshold is not None:
                # Decided pieces leave the search: already too close, or provably far enough.
                lower = _convex_lower_bound(lo, x1, x2, hi, f_lo, f1, f2, f_hi, seg_len[active])
                undecided = (best[active] >= threshold[active]) & (lower < threshold[active])
                if not np.all(undecided):
                    active = active[undecided]
                    lo, hi, x1, x2 = lo[undecided], hi[undecided], x1[undecided], x2[undecided]
                    f_lo, f_hi, f1, f2 = f_lo[undecided], f_hi[undecided], f1[undecided], f2[undecided]
                if len(active) == 0:
                    break
            left = f1 < f2
            f_hi = np.where(left, f2, f_hi)
            f_lo = np.where(left, f_lo, f1)
            hi = np.where(left, x2, hi)
            lo = np.where(left, lo, x1)
            new_x = np.where(left, hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo))
            f_new = self._piece_sdf(piece[active], a[active] + new_x[:, None] * d[active])
            x2, f2, x1, f1 = (
                np.where(left, x1, new_x),
                np.where(left, f1, f_new),
                np.where(left, new_x, x2),
                np.where(left, f_new, f2),
            )
            best[active] = np.minimum(best[active], f_new)
        if threshold is not None and len(active):
            # Still undecided at the resolution: report it blocked (conservative).
            best[active] = np.minimum(best[active], np.nextafter(threshold[active], -np.inf))
        return best

    # ------------------------------------------------------------------------------------------
    # The fcl scene (certification's second opinion, ``planner.world.certify``)

    @property
    def scene(self) -> FclScene:
        """The obstacles as one python-fcl scene, built on first use and owned by this world."""
        if self._scene is None:
            self._scene = FclScene(self.obstacles)
        return self._scene

    def obstacle_name(self, index: int) -> str:
        return self.solids[index].name if 0 <= index < len(self.solids) else "none"

    @property
    def meshes(self) -> list[tuple[FloatArray, int]]:
        return self._meshes


_REBUILT: dict[tuple[str, float, tuple[str | None, ...]], World] = {}


def _rebuilt(bounds: Bounds, margin: float, obstacles: tuple[Obstacle, ...], fingerprint: str) -> World:
    """The world of an unpickled geometry, built once per process (one world at a time is kept)."""
    key = (fingerprint, margin, tuple(ob.id for ob in obstacles))  # names appear in certification reasons
    if key not in _REBUILT:
        _REBUILT.clear()
        _REBUILT[key] = World.from_geometry(bounds, margin, obstacles)
    return _REBUILT[key]


def _convex_lower_bound(
    lo: FloatArray,
    x1: FloatArray,
    x2: FloatArray,
    hi: FloatArray,
    f_lo: FloatArray,
    f1: FloatArray,
    f2: FloatArray,
    f_hi: FloatArray,
    seg_len: FloatArray,
) -> FloatArray:
    """A lower bound of a convex f on [lo, hi] from its values at lo < x1 < x2 < hi.

    The minimum lies in [lo, x2] when f1 <= f2 (mirror otherwise). There, f is above the chord line
    through x1, x2 extended left, and above the chords of [lo, x1] and [x2, hi] extended inwards.
    The distance is also seg_len-Lipschitz in t; the larger of both bounds is returned.
    """
    lipschitz = np.minimum(f1, f2) - seg_len * (hi - lo)
    mirror = f1 > f2
    # Mirror so that the minimum is always in [lo, x2]: t -> -t swaps the roles.
    a0 = np.where(mirror, -hi, lo)
    a1 = np.where(mirror, -x2, x1)
    a2 = np.where(mirror, -x1, x2)
    a3 = np.where(mirror, -lo, hi)
    g0 = np.where(mirror, f_hi, f_lo)
    g1 = np.where(mirror, f2, f1)
    g2 = np.where(mirror, f1, f2)
    g3 = np.where(mirror, f_lo, f_hi)
    tiny = 1e-300
    s12 = (g2 - g1) / np.maximum(a2 - a1, tiny)
    outer = g1 - np.maximum(s12, 0.0) * (a1 - a0)  # on [a0, a1]
    s01 = (g1 - g0) / np.maximum(a1 - a0, tiny)
    s23 = (g3 - g2) / np.maximum(a3 - a2, tiny)
    # On [a1, a2]: f >= max(g1 + s01 (t - a1), g2 + s23 (t - a2)); its minimum over the interval.
    denom = s01 - s23
    with np.errstate(divide="ignore", invalid="ignore"):
        t_star = np.where(np.abs(denom) > tiny, (g2 - s23 * a2 - g1 + s01 * a1) / denom, a1)
    t_star = np.clip(t_star, a1, a2)
    inner = np.maximum(g1 + s01 * (t_star - a1), g2 + s23 * (t_star - a2))
    inner = np.minimum(
        inner, np.minimum(np.maximum(g1 + s01 * 0.0, g2 + s23 * (a1 - a2)), np.maximum(g1 + s01 * (a2 - a1), g2))
    )
    convex = np.minimum(outer, inner)
    out: FloatArray = np.maximum(lipschitz, np.where(np.isfinite(convex), convex, -np.inf))
    return out


def _slab(a: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The parameter interval [t0, t1] within [0, 1] where a + t (b - a) is inside the box [lo, hi].

    Empty where t0 > t1 (the slab test, vectorised over rows).
    """
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / d
        ta = (lo - a) * inv
        tb = (hi - a) * inv
    still = d == 0.0
    inside = (a >= lo) & (a <= hi)
    t_near = np.where(still, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
    t_far = np.where(still, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
    t0 = np.maximum(t_near.max(axis=1), 0.0)
    t1 = np.minimum(t_far.min(axis=1), 1.0)
    return t0, t1


def _mesh_triangles(ob: MeshObstacle, where: str) -> FloatArray:
    v = np.asarray(ob.vertices, dtype=np.float64)
    f = np.asarray(ob.faces, dtype=np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{where}.faces: vertex index out of range 0..{len(v) - 1}")
    import trimesh

    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    if not mesh.is_watertight:
        raise ValueError(f"{where}: the mesh is not closed (watertight), so its inside is undefined")
    return np.asarray(v[f], dtype=np.float64)
