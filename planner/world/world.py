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
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from planner.model import Bounds, BoxObstacle, CylinderObstacle, MeshObstacle, Mission, Obstacle, PrismObstacle
from planner.world import kernels
from planner.world.footprints import Footprints, footprint, prism_footprints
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
    """Edge arrays (K, E, 2) of closed rings (each (k, 2), not repeating the first vertex); a ring with
    fewer than E edges is padded with zero-length edges at its first vertex."""
    counts = np.asarray([len(r) for r in rings])
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])[:, None]
    j = np.arange(int(counts.max()))[None, :]
    k = counts[:, None]
    vertices = np.concatenate(rings)
    a = vertices[np.where(j < k, first + j, first)]
    b = vertices[np.where(j < k, first + (j + 1) % k, first)]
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


def _prism_pieces(
    rings: list[FloatArray], pz: list[tuple[float, float]], owner: list[int]
) -> tuple[list[FloatArray], list[tuple[float, float]], list[int]]:
    """Each prism cut into convex pieces (counter-clockwise rings), with its heights and obstacle."""
    piece_rings: list[FloatArray] = []
    z: list[tuple[float, float]] = []
    piece_owner: list[int] = []
    for ring, zr, k in zip(rings, pz, owner, strict=True):
        for piece in _convex_pieces(Polygon(ring)):
            piece_rings.append(_ring(shapely.orient_polygons(piece)))
            z.append(zr)
            piece_owner.append(k)
    return piece_rings, z, piece_owner


# A golden-section bracket per search: lo, x1, x2, hi and the distances f_lo, f1, f2, f_hi at them.
_Bracket = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


def _undecided(
    bracket: _Bracket, active: IntArray, best: FloatArray, threshold: FloatArray, seg_len: FloatArray
) -> tuple[IntArray, _Bracket]:
    """The searches still open: decided ones (already too close, or provably far enough) leave."""
    lo, x1, x2, hi, f_lo, f1, f2, f_hi = bracket
    lower = _convex_lower_bound(lo, x1, x2, hi, f_lo, f1, f2, f_hi, seg_len[active])
    undecided = (best[active] >= threshold[active]) & (lower < threshold[active])
    if np.all(undecided):
        return active, bracket
    lo, x1, x2, hi, f_lo, f1, f2, f_hi = (x[undecided] for x in bracket)
    return active[undecided], (lo, x1, x2, hi, f_lo, f1, f2, f_hi)


def _keep_nearest(best: FloatArray, who: IntArray, rows: IntArray, values: FloatArray, owners: IntArray) -> None:
    """best[i] = min(best[i], the smallest of ``values`` given for row i), ``who`` its owner (first on ties)."""
    order = np.lexsort((values, rows))
    rows_o, v_o, owners_o = rows[order], values[order], owners[order]
    first = np.unique(rows_o, return_index=True)[1]
    r, v, o = rows_o[first], v_o[first], owners_o[first]
    better = v < best[r]
    best[r[better]] = v[better]
    who[r[better]] = o[better]


@dataclass
class _Assembly:
    """What ``World.from_geometry`` gathers, obstacle by obstacle: solids, prisms (boxes are prisms),
    cylinders and meshes, each with its index in the mission's obstacles."""

    solids: list[Solid] = field(default_factory=list)
    extruded: list[Polygon] = field(default_factory=list)  # boxes' and prisms' footprints, counter-clockwise
    pz: list[tuple[float, float]] = field(default_factory=list)
    owner: list[int] = field(default_factory=list)
    cylinders: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)
    meshes: list[tuple[FloatArray, int]] = field(default_factory=list)

    def add(self, k: int, ob: Obstacle, prints: Footprints) -> None:
        where = f"obstacles[{k}]"
        name = ob.id or where
        if isinstance(ob, BoxObstacle):
            (x0, y0, z0), (x1, y1, z1) = ob.min, ob.max
            self._extruded(k, Solid(name, "box", shapely.box(x0, y0, x1, y1, ccw=True), z0, z1))
        elif isinstance(ob, PrismObstacle):
            self._extruded(k, Solid(name, "prism", footprint(prints, k, where), ob.z_min, ob.z_max))
        elif isinstance(ob, CylinderObstacle):
            cx, cy = ob.center
            self.cylinders.append((cx, cy, ob.radius, ob.z_min, ob.z_max, k))
            # The roadmap's footprint must contain the disc: a circumscribed 32-gon.
            circ = shapely.Point(cx, cy).buffer(ob.radius / math.cos(math.pi / 32), quad_segs=8)
            self.solids.append(Solid(name, "cylinder", circ, ob.z_min, ob.z_max))
        elif isinstance(ob, MeshObstacle):
            tri = _mesh_triangles(ob, where)
            self.meshes.append((tri, k))
            hull = shapely.MultiPoint(tri.reshape(-1, 3)[:, :2]).convex_hull
            if not isinstance(hull, Polygon):
                hull = hull.buffer(1e-3)
            self.solids.append(Solid(name, "mesh", hull, float(tri[..., 2].min()), float(tri[..., 2].max())))

    def _extruded(self, k: int, solid: Solid) -> None:
        self.solids.append(solid)
        self.extruded.append(solid.footprint)
        self.pz.append((solid.z_min, solid.z_max))
        self.owner.append(k)


def _rings(polys: list[Polygon]) -> list[FloatArray]:
    """Each polygon's exterior ring (k, 2), not repeating the first vertex, read in one call."""
    if not polys:
        return []
    xy, which = shapely.get_coordinates(shapely.get_exterior_ring(polys), return_index=True)
    return [r[:-1] for r in np.split(xy, np.flatnonzero(np.diff(which)) + 1)]


def _fingerprint(bounds: Bounds, obstacles: Sequence[Obstacle]) -> str:
    """A key of the geometry: the bounds and the obstacles, not their names."""
    payload = json.dumps(
        {
            "bounds": bounds.model_dump(mode="json"),
            "obstacles": [o.model_dump(mode="json", exclude={"id"}) for o in obstacles],
        },
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:32]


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
    def from_geometry(
        cls, bounds: Bounds, margin: float, obstacles: Sequence[Obstacle], footprints: Footprints | None = None
    ) -> World:
        """The world of a flight region, a safety margin and obstacles (``ValueError`` naming a bad one).

        ``footprints``: the obstacles' ``prism_footprints`` where the caller has built them (validation).
        """
        prints = footprints if footprints is not None else prism_footprints(obstacles)
        if len(prints) != len(obstacles):
            raise ValueError(f"{len(prints)} footprints for {len(obstacles)} obstacles")
        parts = _Assembly()
        for k, ob in enumerate(obstacles):
            parts.add(k, ob, prints)
        rings = _rings(parts.extruded)
        return cls(bounds, margin, parts.solids, rings, parts.pz, parts.owner, parts.cylinders, parts.meshes,
                   _fingerprint(bounds, obstacles), obstacles)

    def restricted_to(self, kept: Sequence[int]) -> World:
        """The world of the obstacles ``kept`` only (same region and margin): a planning corridor."""
        return World.from_geometry(self.bounds, self.margin, [self.obstacles[k] for k in kept])

    def __reduce__(self) -> tuple[object, tuple[Bounds, float, tuple[Obstacle, ...], str]]:
        """A world travels to a worker as its geometry and is rebuilt there once per process."""
        return _rebuilt, (self.bounds, self.margin, self.obstacles, self.fingerprint)

    def _build_pieces(self, rings: list[FloatArray], pz: list[tuple[float, float]], owner: list[int]) -> None:
        """Convex pieces for segment queries and their 2D index (axis-aligned boxes in an STRtree).

        Pieces are numbered prisms' convex pieces first, then cylinders, then mesh triangles; each has
        a kind (0, 1, 2), its index among its kind (``local``), its obstacle, and a 3D box."""
        piece_rings, z, piece_owner = _prism_pieces(rings, pz, owner)
        self._n_prism_pieces = len(piece_rings)
        self._qa, self._qb, self._q_mid, self._q_half = _prism_arrays(piece_rings, z)
        qz = np.asarray(z, dtype=np.float64).reshape(-1, 2)
        xy = [np.asarray([r.min(axis=0) for r in piece_rings]).reshape(-1, 2),
              np.asarray([r.max(axis=0) for r in piece_rings]).reshape(-1, 2)]
        lo_parts = [np.column_stack([xy[0], qz[:, 0]])]
        hi_parts = [np.column_stack([xy[1], qz[:, 1]])]
        kinds = [np.zeros(len(piece_rings), dtype=np.int64)]
        local = [np.arange(len(piece_rings))]
        owners = [np.asarray(piece_owner, dtype=np.int64)]
        c_lo = np.column_stack([self._c_center - self._c_radius[:, None], self._c_mid - self._c_half])
        c_hi = np.column_stack([self._c_center + self._c_radius[:, None], self._c_mid + self._c_half])
        lo_parts.append(c_lo)
        hi_parts.append(c_hi)
        kinds.append(np.ones(len(c_lo), dtype=np.int64))
        local.append(np.arange(len(c_lo)))
        owners.append(self._c_owner)
        tri_list = [t for t, _ in self._meshes]
        self._tri = np.concatenate(tri_list) if tri_list else np.zeros((0, 3, 3))
        lo_parts.append(self._tri.min(axis=1))
        hi_parts.append(self._tri.max(axis=1))
        kinds.append(np.full(len(self._tri), 2, dtype=np.int64))
        local.append(np.arange(len(self._tri)))
        owners.append(np.asarray([k for t, k in self._meshes for _ in range(len(t))], dtype=np.int64))
        self._piece_kind = np.concatenate(kinds)
        self._piece_local = np.concatenate(local).astype(np.int64)
        self._piece_owner = np.concatenate(owners)
        self._piece_lo = np.concatenate(lo_parts).astype(np.float64)
        self._piece_hi = np.concatenate(hi_parts).astype(np.float64)
        pad = 1e-6
        lo, hi = self._piece_lo - pad, self._piece_hi + pad
        self._tree = shapely.STRtree(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])) if len(lo) else None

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
        _keep_nearest(best, who, si, d, oj)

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
        best = self._segment_upper_bound(a, b, cap, threshold)
        si, pj, t0, t1 = self._segment_candidates(a, b, np.maximum(best, 0.0) + 1e-9)
        if len(si):
            seg_len = np.linalg.norm(b - a, axis=1)
            span = float(np.max((t1 - t0) * seg_len[si]))
            iters = int(np.clip(math.ceil(math.log(tolerance / max(span, tolerance)) / math.log(_GOLDEN)), 2, 90))
            need = None if threshold is None else threshold[si]
            vals = self._golden(a[si], b[si], pj, seg_len[si], t0, t1, iters, need)
            _keep_nearest(best, who, si, vals, self._piece_owner[pj])
        if self._meshes:
            self._mesh_endpoint_sign(a, b, best, who)
        return np.minimum(best, cap), who

    def _segment_upper_bound(
        self, a: FloatArray, b: FloatArray, cap: float, threshold: FloatArray | None
    ) -> FloatArray:
        """What each segment's clearance is known to be at most, which bounds the search radius."""
        assert self._tree is not None
        if threshold is not None:
            return threshold.astype(np.float64, copy=True)
        if not math.isinf(cap):
            return np.full(len(a), cap, dtype=np.float64)
        # An upper bound from the 2D-nearest pieces at both endpoints limits the search radius.
        best = np.full(len(a), np.inf)
        for end in (a, b):
            si, pj = self._tree.query_nearest(shapely.points(end[:, :2]))
            np.minimum.at(best, si, self._piece_sdf(pj, end[si]))
        return best

    def _segment_candidates(
        self, a: FloatArray, b: FloatArray, radius: FloatArray
    ) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
        """(segment, piece) pairs that may come within ``radius``, and the parameter span [t0, t1] where."""
        assert self._tree is not None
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
        return si[keep], pj[keep], t0[keep], t1[keep]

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
        bracket: _Bracket = (lo, x1, x2, hi, f_lo, f1, f2, f_hi)
        active = np.arange(m)
        for _ in range(iters):
            if threshold is not None:
                active, bracket = _undecided(bracket, active, best, threshold, seg_len)
                if len(active) == 0:
                    break
            bracket, f_new = self._golden_step(bracket, piece[active], a[active], d[active])
            best[active] = np.minimum(best[active], f_new)
        if threshold is not None and len(active):
            # Still undecided at the resolution: report it blocked (conservative).
            best[active] = np.minimum(best[active], np.nextafter(threshold[active], -np.inf))
        return best

    def _golden_step(
        self, bracket: _Bracket, piece: IntArray, a: FloatArray, d: FloatArray
    ) -> tuple[_Bracket, FloatArray]:
        """One golden-section step: the bracket shrinks to the side of the lower inner value."""
        lo, x1, x2, hi, f_lo, f1, f2, f_hi = bracket
        left = f1 < f2
        f_hi = np.where(left, f2, f_hi)
        f_lo = np.where(left, f_lo, f1)
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new_x = np.where(left, hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo))
        f_new = self._piece_sdf(piece, a + new_x[:, None] * d)
        x2, f2, x1, f1 = (
            np.where(left, x1, new_x),
            np.where(left, f1, f_new),
            np.where(left, new_x, x2),
            np.where(left, f_new, f2),
        )
        return (lo, x1, x2, hi, f_lo, f1, f2, f_hi), f_new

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
