"""Roadmap seeding (the default engine): a visibility roadmap of the free space and shortest paths on it.

Built once per world and geometry class (margin, ceiling) and independent of the mission's nodes, so
a stored path depends only on the world, the class, its endpoints and the settings (what the path
database is keyed by). Nodes are the corners of every obstacle's footprint grown by the planning
clearance (margin + extra clearance), at several altitudes between the obstacle's bottom and top,
on its roof and, for an elevated obstacle, under it. Edges join each corner to its nearest
neighbours, each certified by an exact segment-clearance query. A mission node is attached to its
nearest corners by certified edges, and the seed of a pair (p, q) is the best
p -> corner -> ... -> corner -> q chain, from Dijkstra searches (scipy.sparse.csgraph) started only
at the corners the pairs' sources attach to (a mission with a few nodes pays for a few hundred
searches, not one from every corner). ``refine`` then pulls it taut against the inflated obstacles
(a certified local shortening).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planner.world import World

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ALL_PAIRS_MAX = 3000  # corners up to which the seeds search from the sources' attached corners (K x V rows)
RESOLUTION = 0.01  # metres: a move or edge within 1 cm of its clearance is refused (conservative, cheap)


@dataclass(frozen=True)
class RoadmapSettings:
    """How fine the roadmap is (the defaults are the product's; the bench reference is finer)."""

    altitudes: int = 3
    roof_spacing: float = 40.0  # metres between roof nodes along a footprint edge, so paths cross roofs
    neighbours: int = 60
    attach: int = 300
    cylinder_sides: int = 12


@dataclass(frozen=True)
class Roadmap:
    """Corner nodes (V, 3) and the certified corner graph (edge weights: lengths)."""

    corners: FloatArray
    clearance: float
    ceiling: float
    settings: RoadmapSettings
    graph: csr_matrix  # (V, V)
    n_edges: int


@dataclass(frozen=True)
class Attachment:
    """Each mission point's certified edges to its nearest corners (inf weight where blocked)."""

    corner: IntArray  # (n, K)
    weight: FloatArray  # (n, K)


def corner_nodes(world: World, clearance: float, ceiling: float, settings: RoadmapSettings) -> FloatArray:
    """Candidate roadmap nodes around every obstacle, kept only where they are clear and in bounds."""
    grow = clearance + max(0.05, 0.02 * clearance)  # a little slack so corners are strictly clear
    floor = float(world.bounds_min[2])
    sides = settings.cylinder_sides
    out: list[FloatArray] = []
    for solid in world.solids:
        if solid.kind == "cylinder":
            # The footprint circumscribes the disc; grow it and circumscribe again.
            c = solid.footprint.centroid
            radius = float(np.max(np.hypot(*(np.asarray(solid.footprint.exterior.coords) - [c.x, c.y]).T)))
            r = (radius + grow) / math.cos(math.pi / sides)
            ang = 2 * math.pi * (np.arange(sides) + 0.5) / sides
            xy = np.column_stack([c.x + r * np.cos(ang), c.y + r * np.sin(ang)])
            roof = xy
        else:
            grown = shapely.orient_polygons(solid.footprint.buffer(grow, join_style="mitre", mitre_limit=2.0))
            ring = np.asarray(grown.exterior.coords)[:-1]
            d1 = ring - np.roll(ring, 1, axis=0)
            d2 = np.roll(ring, -1, axis=0) - ring
            xy = ring[d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 1e-9]  # convex corners: a shortest path
            # never bends at a reflex one; on the roof also points along the edges, where paths cross it.
            roof = np.asarray(shapely.segmentize(grown, settings.roof_spacing).exterior.coords)[:-1]
        frac = (np.arange(settings.altitudes) + 0.5) / settings.altitudes
        for z in solid.z_min + frac * (solid.z_max - solid.z_min):
            out.append(np.column_stack([xy, np.full(len(xy), z)]))
        if solid.z_max + grow <= ceiling:
            out.append(np.column_stack([roof, np.full(len(roof), solid.z_max + grow)]))
        if solid.z_min - grow >= floor:
            out.append(np.column_stack([roof, np.full(len(roof), solid.z_min - grow)]))  # under it
    if not out:
        return np.zeros((0, 3))
    nodes = np.vstack(out)
    lo, hi = world.bounds_min.copy(), world.bounds_max.copy()
    hi[2] = min(hi[2], ceiling)
    nodes = nodes[np.all((nodes >= lo) & (nodes <= hi), axis=1)]
    # Each node as a zero-length segment: the capped query looks only at pieces within the clearance, where
    # ``clearance`` would search for the nearest one (over a DEM's ground layers, 8x the CPU for the same nodes).
    return nodes[world.segment_is_clear(nodes, nodes, clearance)]


def build_roadmap(
    world: World, clearance: float, ceiling: float, settings: RoadmapSettings = RoadmapSettings()
) -> Roadmap:
    """The corner roadmap of one geometry class; ``clearance`` is the planning clearance."""
    corners = corner_nodes(world, clearance, ceiling, settings)
    v = len(corners)
    if v < 2:
        return Roadmap(corners, clearance, ceiling, settings, csr_matrix((v, v)), 0)
    k = min(settings.neighbours + 1, v)
    _, nn = cKDTree(corners).query(corners, k=k)
    cand = np.sort(np.column_stack([np.repeat(np.arange(v), k), np.asarray(nn).reshape(-1)]), axis=1)
    cand = np.unique(cand[cand[:, 0] != cand[:, 1]], axis=0)
    ok = world.segment_is_clear(corners[cand[:, 0]], corners[cand[:, 1]], clearance, resolution=RESOLUTION)
    edges = cand[ok]
    length = np.maximum(np.linalg.norm(corners[edges[:, 0]] - corners[edges[:, 1]], axis=1), 1e-9)
    graph = coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(v, v)).tocsr()
    return Roadmap(corners, clearance, ceiling, settings, graph, len(edges))


def attach(world: World, roadmap: Roadmap, points: FloatArray, point_clearance: FloatArray) -> Attachment:
    """Certified edges from each point to its nearest corners; an edge keeps the planning clearance,
    or the point's own clearance where that is smaller (a path cannot do better at its endpoint)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v = len(roadmap.corners)
    if v == 0:
        return Attachment(np.zeros((len(points), 0), dtype=np.int64), np.zeros((len(points), 0)))
    k = min(roadmap.settings.attach, v)
    _, nn = cKDTree(roadmap.corners).query(points, k=k)
    nn = np.asarray(nn, dtype=np.int64).reshape(len(points), k)
    a = np.repeat(points, k, axis=0)
    b = roadmap.corners[nn.reshape(-1)]
    need = np.repeat(np.minimum(point_clearance, roadmap.clearance), k)
    ok = world.segment_is_clear(a, b, need, resolution=RESOLUTION).reshape(len(points), k)
    w = np.where(ok, np.linalg.norm(a - b, axis=1).reshape(len(points), k), np.inf)
    return Attachment(nn, w)


def seed_paths(
    roadmap: Roadmap,
    points: FloatArray,
    att: Attachment,
    pairs: IntArray,
) -> list[FloatArray | None]:
    """The shortest roadmap polyline for each pair (p, q) of point indices (None: no roadmap path).

    For each source p, ``reach[c] = min over p's attachments c1 of w(p, c1) + D[c1, c]`` is one
    (attach x V) min; the pair's best chain then is ``min over q's attachments c2 of reach[c2] + w(c2, q)``.
    D's rows are searched only from the corners the sources attach to (Dijkstra from each, the same rows
    as from every corner, ties included); on a big roadmap, from the sources themselves.
    """
    out: list[FloatArray | None] = [None] * len(pairs)
    if att.corner.shape[1] == 0 or len(pairs) == 0:
        return out
    if len(roadmap.corners) > ALL_PAIRS_MAX:
        return _seed_paths_from_nodes(roadmap, points, att, pairs)
    sources = np.unique(pairs[:, 0])
    starts = np.unique(att.corner[sources][np.isfinite(att.weight[sources])])
    dist, pred = dijkstra(roadmap.graph, directed=False, indices=starts, return_predecessors=True)
    row = np.full(len(roadmap.corners), -1, dtype=np.int64)
    row[starts] = np.arange(len(starts))
    for p in sources:
        rows = np.flatnonzero(pairs[:, 0] == p)
        reach_from = np.full((att.corner.shape[1], len(roadmap.corners)), np.inf)
        finite = np.isfinite(att.weight[p])
        reach_from[finite] = dist[row[att.corner[p, finite]]]
        via_dist = att.weight[p][:, None] + reach_from  # (K, V)
        via = np.argmin(via_dist, axis=0)
        reach = via_dist[via, np.arange(via_dist.shape[1])]
        q = pairs[rows, 1]
        total = reach[att.corner[q]] + att.weight[q]  # (rows, K)
        k2 = np.argmin(total, axis=1)
        best = total[np.arange(len(rows)), k2]
        for r, k in enumerate(rows):
            if not math.isfinite(best[r]):
                continue
            c2 = int(att.corner[q[r], k2[r]])
            c1 = int(att.corner[p, via[c2]])
            chain = _chain(pred[row[c1]], c1, c2)
            out[k] = np.vstack([points[p], roadmap.corners[chain], points[q[r]]])
    return out


def _chain(pred: NDArray[np.int32], c1: int, c2: int) -> list[int]:
    """Corner indices of the shortest corner path c1 -> c2 (both included), from c1's predecessor row."""
    out = [c2]
    while out[-1] != c1:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def _seed_paths_from_nodes(roadmap: Roadmap, points: FloatArray, att: Attachment, pairs: IntArray) -> list[
    FloatArray | None
]:
    """``seed_paths`` on a big roadmap: one Dijkstra search from each source node instead of its attachments.

    The graph gets every mission node twice, as a source (edges out to its attachments only) and as a
    sink (edges in only), so a chain never passes through another node: the same best
    p -> corner -> ... -> corner -> q chain (a tie between equal chains may be broken otherwise).
    """
    v, n = len(roadmap.corners), len(points)
    g = roadmap.graph.tocoo()
    ok = np.isfinite(att.weight)
    node, slot = np.nonzero(ok)
    corner = att.corner[node, slot]
    weight = np.maximum(att.weight[node, slot], 1e-9)
    rows = np.concatenate([g.row, g.col, v + node, corner])
    cols = np.concatenate([g.col, g.row, corner, v + n + node])
    size = v + 2 * n
    graph = coo_matrix((np.concatenate([g.data, g.data, weight, weight]), (rows, cols)), shape=(size, size))
    sources = np.unique(pairs[:, 0])
    dist, pred = dijkstra(graph.tocsr(), directed=True, indices=v + sources, return_predecessors=True)
    row_of = {int(p): r for r, p in enumerate(sources)}
    out: list[FloatArray | None] = [None] * len(pairs)
    for k, (p, q) in enumerate(pairs.tolist()):
        r = row_of[p]
        sink = v + n + q
        if not math.isfinite(dist[r, sink]):
            continue
        chain: list[int] = []
        cur = int(pred[r, sink])
        while cur != v + p:
            chain.append(cur)
            cur = int(pred[r, cur])
        out[k] = np.vstack([points[p], roadmap.corners[chain[::-1]], points[q]])
    return out


# ----------------------------------------------------------------------------------------------
# Certified local refinement


def refine(
    world: World,
    paths: list[FloatArray],
    clearance: FloatArray,
    ceiling: float,
    rounds: int = 6,
    tries: int = 3,
) -> list[FloatArray]:
    """Pull each polyline taut while every segment keeps ``clearance[i]``; endpoints stay fixed.

    Each round moves every interior vertex (odd ones, then even ones, so neighbours stay put) first
    to the altitude that minimises its two segments for its horizontal position, then towards the
    closest point of the chord between its neighbours; a move is cut by 4 until both new segments
    keep the clearance (up to ``tries`` times). Both moves can only shorten the path (the length of
    the two segments is convex in the vertex), so the result is never longer than the input.
    Vertices that end on their chord are dropped; a path whose vertices stopped moving is done. A move
    that failed is not tried again until the vertex or a neighbour moves (it would fail the same way).
    """
    if not paths:
        return []
    lo = world.bounds_min.copy()
    hi = world.bounds_max.copy()
    hi[2] = min(hi[2], ceiling)
    x, count = _pad(paths)
    need = np.asarray(clearance, dtype=np.float64)
    active = count > 2
    stuck = np.zeros((*x.shape[:2], 2), dtype=bool)  # per vertex and move: failed, nothing changed since
    for _ in range(rounds):
        if not np.any(active):
            break
        moved = np.zeros(len(x), dtype=bool)
        for parity in (1, 0):
            for mode in (0, 1):
                moved |= _move_vertices(world, x, count, active, need, lo, hi, parity, mode, tries, stuck)
        before = count
        x, count = _drop_collinear(x, count)
        stuck = stuck[:, : x.shape[1]]
        stuck[count != before] = False  # vertices were renumbered
        active = moved & (count > 2)
    return [x[k, : count[k]].copy() for k in range(len(x))]


def _pad(paths: list[FloatArray]) -> tuple[FloatArray, IntArray]:
    count = np.array([len(p) for p in paths], dtype=np.int64)
    x = np.empty((len(paths), int(count.max()), 3))
    for k, p in enumerate(paths):
        x[k, : len(p)] = p
        x[k, len(p) :] = p[-1]
    return x, count


def _move_vertices(
    world: World,
    x: FloatArray,
    count: IntArray,
    active: NDArray[np.bool_],
    need: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    parity: int,
    mode: int,
    tries: int,
    stuck: NDArray[np.bool_],
) -> NDArray[np.bool_]:
    """One vectorised move (0: altitude, 1: chord) of the interior vertices of one parity.

    Returns which paths moved; updates ``stuck`` (vertex, move) flags.
    """
    moved = np.zeros(len(x), dtype=bool)
    pk, pv = _movable(x, count, active, stuck, parity, mode)
    if len(pk) == 0:
        return moved
    prev, cur, nxt = x[pk, pv - 1], x[pk, pv], x[pk, pv + 1]
    target = _target(prev, cur, nxt, mode)
    step = target - cur
    gain = _two(prev, cur, nxt) - _two(prev, target, nxt)
    pending = np.flatnonzero(gain > 1e-3)  # moves worth less than a millimetre are not tried
    scale = 1.0
    for _ in range(tries):
        if len(pending) == 0:
            break
        cand = np.clip(cur[pending] + scale * step[pending], lo, hi)
        ok = _both_clear(world, prev[pending], cand, nxt[pending], need[pk[pending]])
        done = pending[ok]
        x[pk[done], pv[done]] = cand[ok]
        moved[pk[done]] = True
        for dv in (-1, 0, 1):  # a moved vertex changes its own and its neighbours' targets
            stuck[pk[done], pv[done] + dv, :] = False
        pending = pending[~ok]
        scale /= 4.0
    stuck[pk[pending], pv[pending], mode] = True
    return moved


def _movable(x: FloatArray, count: IntArray, active: NDArray[np.bool_], stuck: NDArray[np.bool_], parity: int,
             mode: int) -> tuple[IntArray, IntArray]:
    """(path, vertex) indices of the interior vertices of one parity on active paths, not stuck for this move."""
    v = np.arange(x.shape[1])
    mask = (
        (v[None, :] >= 1)
        & (v[None, :] <= count[:, None] - 2)
        & (v[None, :] % 2 == parity)
        & active[:, None]
        & ~stuck[:, :, mode]
    )
    pk, pv = np.nonzero(mask)
    return pk, pv


def _target(prev: FloatArray, cur: FloatArray, nxt: FloatArray, mode: int) -> FloatArray:
    """Where each vertex would go: (0) the altitude on the line between its neighbours at its horizontal
    position's share of the way, or (1) the closest point of the chord between its neighbours."""
    if mode == 0:
        h1 = np.linalg.norm(cur[:, :2] - prev[:, :2], axis=1)
        h2 = np.linalg.norm(nxt[:, :2] - cur[:, :2], axis=1)
        w = np.where(h1 + h2 > 1e-9, h1 / np.maximum(h1 + h2, 1e-9), 0.5)
        target = cur.copy()
        target[:, 2] = prev[:, 2] + w * (nxt[:, 2] - prev[:, 2])
        return target
    chord = nxt - prev
    t = np.einsum("ij,ij->i", cur - prev, chord) / np.maximum(np.einsum("ij,ij->i", chord, chord), 1e-18)
    out: FloatArray = prev + np.clip(t, 0.0, 1.0)[:, None] * chord
    return out


def _both_clear(world: World, prev: FloatArray, cand: FloatArray, nxt: FloatArray,
                need: FloatArray) -> NDArray[np.bool_]:
    """Whether both segments through each candidate vertex keep their clearance (one certified query)."""
    n = len(cand)
    ok2 = world.segment_is_clear(np.concatenate([prev, cand]), np.concatenate([cand, nxt]),
                                 np.concatenate([need, need]), resolution=RESOLUTION)
    out: NDArray[np.bool_] = ok2[:n] & ok2[n:]
    return out


def _two(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    out: FloatArray = np.linalg.norm(b - a, axis=1) + np.linalg.norm(c - b, axis=1)
    return out


def _drop_collinear(x: FloatArray, count: IntArray, tol: float = 1e-9) -> tuple[FloatArray, IntArray]:
    """Remove repeated vertices, then interior vertices lying on the segment between their neighbours.

    Without repeats, all such vertices can go at once: if b lies on [a, c] and c on [b, d], then a, b,
    c, d are collinear.
    """
    v = np.arange(x.shape[1])
    interior = (v[None, :] >= 1) & (v[None, :] <= count[:, None] - 2)
    step = np.zeros(x.shape[:2])
    step[:, 1:] = np.linalg.norm(np.diff(x, axis=1), axis=2)
    x, count = _compact(x, count, interior & (step <= tol))
    ab = np.linalg.norm(np.diff(x, axis=1), axis=2)  # (P, K-1)
    ac = np.linalg.norm(x[:, 2:] - x[:, :-2], axis=2)  # (P, K-2)
    drop = np.zeros(x.shape[:2], dtype=bool)
    inner = np.arange(1, x.shape[1] - 1)[None, :] <= count[:, None] - 2
    drop[:, 1:-1] = inner & (ab[:, :-1] + ab[:, 1:] - ac <= tol)
    return _compact(x, count, drop)


def _compact(x: FloatArray, count: IntArray, drop: NDArray[np.bool_]) -> tuple[FloatArray, IntArray]:
    if not np.any(drop):
        return x, count
    keep = ~drop & (np.arange(x.shape[1])[None, :] < count[:, None])
    new_count = keep.sum(axis=1)
    order = np.argsort(~keep, axis=1, kind="stable")
    y = np.take_along_axis(x, order[:, :, None], axis=1)
    width = int(new_count.max())
    y = y[:, :width].copy()
    pad = np.arange(width)[None, :] >= new_count[:, None]
    last = y[np.arange(len(y)), new_count - 1]
    y[pad] = np.broadcast_to(last[:, None, :], y.shape)[pad]
    return y, new_count


def path_length(p: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
