"""Geofence and rally items: the area as an inclusion polygon, safe obstacles as exclusion zones, the depot
as a rally point.

Autopilot fences are 2D footprints without a height, so an exclusion zone over an obstacle that some
UAV legitimately flies over (or whose inflated footprint holds the depot or a task) would contradict
the plan and trigger a breach mid-mission. Such obstacles are not fenced, and the report says why.

The fence is fitted to the vehicle's storage (``FenceCapacity``): the obstacles nearest the routes come
first; a footprint that costs too much is simplified outward but never past its margin-inflated outline
(which no route enters), and neighbours whose inflated outlines touch may share one polygon. What does
not fit is left unfenced, and its decision says so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPoint, Point, Polygon
from shapely.geometry.base import BaseGeometry

from gcs.mavlink.geodesy import LocalFrame, to_e7
from gcs.mavlink.items import Autopilot, Cmd, Frame, MissionItem, MissionType
from planner.model import BoxObstacle, CylinderObstacle, MeshObstacle, Mission, Obstacle, Plan, PrismObstacle

# The parameter that holds the fence's maximum altitude, per autopilot (fence items have no height).
CEILING_PARAMETER: dict[str, str] = {"px4": "GF_MAX_VER_DIST", "ardupilot": "FENCE_ALT_MAX"}


@dataclass(frozen=True)
class FenceCapacity:
    """How much fence (and rally) a vehicle stores.

    ``items``: the largest MISSION_COUNT it accepts for the fence type (every polygon vertex and every
    circle is one item). ``storage_bytes``: ArduPilot's fence storage, which also binds
    (AC_PolyFence_loader: a 4-byte header, 2 + 8 n bytes per polygon of n vertices, 13 per circle);
    None where only the item count binds (PX4's dataman keeps one record per item).
    """

    items: int
    storage_bytes: int | None = None
    rally_items: int = 1
    max_polygon_vertices: int = 255  # ArduPilot stores a polygon's vertex count in one byte

    def __post_init__(self) -> None:
        if self.items < 0 or self.rally_items < 0:
            raise ValueError("fence / rally capacities must be >= 0 items")
        if self.storage_bytes is not None and self.storage_bytes < 0:
            raise ValueError("storage_bytes must be >= 0")


# What the real SITL vehicles hold (docs/mavlink.md, "Real autopilots (SITL)"): ArduCopter 4.7.0-dev SITL: 70
# fence items (StorageFence 48 + 256 + 256 = 560 bytes, max_items = 560 / 8), 46 rally points
# ("Only 46 items are supported"); PX4 v1.16.0 SITL: 64 fence items (DM_KEY_FENCE_POINTS_MAX), 32 rally
# points (MISSION_COUNT probed). Real boards differ: the capacity is a per-vehicle setting.
DEFAULT_CAPACITY: dict[str, FenceCapacity] = {
    "ardupilot": FenceCapacity(items=70, storage_bytes=560, rally_items=46),
    "px4": FenceCapacity(items=64, rally_items=32),
}
AP_FENCE_HEADER_BYTES = 4 + 1  # the format header, and the end-of-storage marker written after the last fence


@dataclass(frozen=True)
class FenceOptions:
    rally_altitude: float = 30.0  # metres above the depot
    clearance: float = 1.0  # extra metres between a fence and any flown path (the chord tolerance)
    circle_segments: int = 0  # >0: cylinders as polygons instead of circles (autopilots without circles)
    capacity: FenceCapacity | None = None  # None: the autopilot's default (DEFAULT_CAPACITY)


@dataclass(frozen=True)
class FenceDecision:
    """Whether one obstacle became an exclusion zone, and why."""

    obstacle: str
    fenced: bool
    reason: str


@dataclass
class FencePlan:
    fence: list[MissionItem]
    rally: list[MissionItem]
    decisions: list[FenceDecision] = field(default_factory=list)
    ceiling: tuple[str, float] | None = None  # (parameter, metres) to set for the maximum altitude
    capacity: FenceCapacity | None = None  # what the fence was fitted to
    storage_bytes: int = 0  # ArduPilot fence storage the items take (header included)
    notes: list[str] = field(default_factory=list)

    @property
    def fenced(self) -> list[str]:
        return [d.obstacle for d in self.decisions if d.fenced]

    @property
    def unfenced(self) -> list[str]:
        return [d.obstacle for d in self.decisions if not d.fenced]


def obstacle_name(obstacle: Obstacle, index: int) -> str:
    return obstacle.id or f"obstacles[{index}]"


def footprint(obstacle: Obstacle) -> tuple[BaseGeometry, float]:
    """The obstacle's 2D footprint (before inflation) and its top, metres."""
    if isinstance(obstacle, BoxObstacle):
        (x0, y0, _), (x1, y1, z1) = obstacle.min, obstacle.max
        return Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]), z1
    if isinstance(obstacle, PrismObstacle):
        poly = Polygon(obstacle.polygon)
        return (poly if poly.is_valid else shapely.make_valid(poly).convex_hull), obstacle.z_max
    if isinstance(obstacle, CylinderObstacle):
        return Point(obstacle.center).buffer(obstacle.radius, 64), obstacle.z_max
    assert isinstance(obstacle, MeshObstacle)
    pts = np.asarray(obstacle.vertices, dtype=np.float64)
    return MultiPoint([tuple(q) for q in pts[:, :2]]).convex_hull, float(pts[:, 2].max())


Shape = tuple[str, tuple[tuple[float, float], ...], float]
"""('circle', ((cx, cy),), radius) or ('polygon', ring, 0.0), local metres."""


def shape_cost(shape: Shape) -> tuple[int, int]:
    """(fence items, ArduPilot storage bytes) of one exclusion shape."""
    if shape[0] == "circle":
        return 1, 1 + 12
    n = len(shape[1])
    return n, 1 + 1 + 8 * n


def _ring(poly: Polygon) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in list(poly.exterior.coords)[:-1])


def _line_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> np.ndarray | None:
    """Where the line through p1 -> p2 meets the line through q1 -> q2 (None when parallel)."""
    d1, d2 = p2 - p1, q2 - q1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        return None
    t = ((q1[0] - p1[0]) * d2[1] - (q1[1] - p1[1]) * d2[0]) / den
    cross: np.ndarray = p1 + t * d1
    return cross


def simplified_outward(base: BaseGeometry, limit: BaseGeometry, min_vertices: int = 3) -> list[Polygon]:
    """Polygons with fewer and fewer vertices that cover ``base`` and stay inside ``limit``.

    Starts from the convex hull of ``base`` and removes one edge at a time by extending its two
    neighbours until they meet (the removal that adds the least area first); a polygon that would
    leave ``limit`` (the margin-inflated outline) is not taken. The first entry has the most vertices.
    """
    hull = base.convex_hull
    if not isinstance(hull, Polygon):
        return []
    room = limit.buffer(1e-6)
    pts = [np.array(p) for p in _ring(shapely.geometry.polygon.orient(hull, 1.0))]
    out: list[Polygon] = []
    while len(pts) > min_vertices:
        n = len(pts)
        options: list[tuple[float, list[np.ndarray]]] = []
        for i in range(n):  # remove edge i -> i+1
            a, b, c, d = pts[(i - 1) % n], pts[i], pts[(i + 1) % n], pts[(i + 2) % n]
            x = _line_cross(a, b, d, c)
            if x is None:
                continue
            # the meeting point must lie beyond b (on a -> b) and beyond c (on d -> c): outward
            if np.dot(x - b, b - a) < -1e-9 or np.dot(x - c, c - d) < -1e-9:
                continue
            added = 0.5 * abs(float((c[0] - b[0]) * (x[1] - b[1]) - (c[1] - b[1]) * (x[0] - b[0])))
            options.append((added, [*pts[:i], x, *pts[i + 2:]] if i + 1 < n else [x, *pts[1:i]]))
        for _, cand in sorted(options, key=lambda o: o[0]):
            poly = Polygon([(float(q[0]), float(q[1])) for q in cand])
            if poly.is_valid and room.contains(poly):
                pts = cand
                out.append(poly)
                break
        else:
            break
    return out


def candidate_shapes(obstacle: Obstacle, base: BaseGeometry, zone: BaseGeometry, margin: float,
                     circle_segments: int) -> list[Shape]:
    """Exclusion shapes for one obstacle, most exact first: each covers the footprint and stays within
    the margin-inflated outline ``zone`` (so no route that respects the margin can touch it)."""
    if isinstance(obstacle, CylinderObstacle):
        r = obstacle.radius + margin
        if circle_segments <= 0:
            return [("circle", ((float(obstacle.center[0]), float(obstacle.center[1])),), r)]
        return [("polygon", _ring(Point(obstacle.center).buffer(r, circle_segments)), 0.0)]
    poly = zone if isinstance(zone, Polygon) else zone.convex_hull
    if not isinstance(poly, Polygon) or len(_ring(poly)) < 3:
        return []
    shapes: list[Shape] = [("polygon", _ring(poly), 0.0)]
    for simpler in simplified_outward(base, zone):
        if len(_ring(simpler)) < len(shapes[-1][1]):
            shapes.append(("polygon", _ring(simpler), 0.0))
    circle = shapely.minimum_bounding_circle(base)
    radius = float(shapely.minimum_bounding_radius(base))
    if radius > 0 and zone.buffer(1e-6).contains(circle):
        c = circle.centroid
        shapes.append(("circle", ((float(c.x), float(c.y)),), radius))
    return shapes


@dataclass
class _Candidate:
    names: list[str]
    distance: float  # to the nearest flown path, metres
    shapes: list[Shape]  # most exact first
    chosen: int = -1  # index into shapes; -1: not fenced

    def cheapest(self) -> int:
        return min(range(len(self.shapes)), key=lambda k: shape_cost(self.shapes[k]))


def _fit(cands: list[_Candidate], items: int, storage: int | None) -> None:
    """Choose a shape per candidate within the budget: nearest the routes first, each at its cheapest;
    then, nearest first again, the most exact shape the remaining budget allows."""
    used_items, used_bytes = 0, 0

    def fits(di: int, db: int) -> bool:
        return used_items + di <= items and (storage is None or used_bytes + db <= storage)

    order = sorted(cands, key=lambda c: c.distance)
    for c in order:
        k = c.cheapest()
        di, db = shape_cost(c.shapes[k])
        if fits(di, db):
            c.chosen = k
            used_items, used_bytes = used_items + di, used_bytes + db
    for c in order:
        if c.chosen < 0:
            continue
        ci, cb = shape_cost(c.shapes[c.chosen])
        for k in range(c.chosen):
            di, db = shape_cost(c.shapes[k])
            if fits(di - ci, db - cb):
                c.chosen = k
                used_items, used_bytes = used_items + di - ci, used_bytes + db - cb
                break


def _describe(shape: Shape, shapes: list[Shape], margin: float) -> str:
    if shape[0] == "circle":
        how = f"exclusion circle, radius {shape[2]:.1f} m"
    else:
        how = f"exclusion polygon, {len(shape[1])} vertices"
    exact = shapes[0]
    if shape is not exact:
        was = "a circle" if exact[0] == "circle" else f"{len(exact[1])} vertices"
        how += f" (simplified outward from {was}, within the {margin:g} m margin, to fit the vehicle)"
    else:
        how += f" (margin {margin:g} m)"
    return how


_Flown = list[tuple[str, BaseGeometry]]  # (who or what, its 2D geometry): what a fence must not cut off


def _flown(plan: Plan, mission: Mission) -> tuple[_Flown, _Flown]:
    """Everything flown (trajectories and the straight legs between their samples, by UAV) and the fixed
    points (the depot and the tasks) a fence zone must leave free."""
    flown: _Flown = []
    for up in plan.uavs:
        if up.trajectory is not None and len(up.trajectory.position) >= 2:
            flown.append((up.uav, LineString([q[:2] for q in up.trajectory.position])))
        for leg in up.legs:
            if len(leg.raw_path) >= 2:
                flown.append((up.uav, LineString([q[:2] for q in leg.raw_path])))
    fixed: _Flown = [("the depot", Point(mission.depot.position[:2]))]
    fixed += [(f"task {t.id}", Point(t.position[:2])) for t in mission.tasks]
    return flown, fixed


@dataclass
class _Zones:
    """The obstacles considered for the fence: who is a candidate (with its shapes) and who was ruled out."""

    order: list[str] = field(default_factory=list)  # every obstacle's name, in the mission's order
    decisions: dict[str, FenceDecision] = field(default_factory=dict)
    candidates: list[_Candidate] = field(default_factory=list)
    zones: dict[str, tuple[BaseGeometry, BaseGeometry]] = field(default_factory=dict)  # name -> (base, zone)


def _zones(plan: Plan, mission: Mission, options: FenceOptions) -> _Zones:
    """Each obstacle's inflated footprint as a fence candidate, unless a route or a task needs its ground."""
    flown, fixed = _flown(plan, mission)
    routes = shapely.union_all([g for _, g in flown] + [g for _, g in fixed])
    margin = mission.safety_margin
    out = _Zones()
    for k, obstacle in enumerate(mission.obstacles):
        name = obstacle_name(obstacle, k)
        out.order.append(name)
        base, top = footprint(obstacle)
        zone = base.buffer(margin, join_style="mitre", mitre_limit=2.0)
        guard = zone.buffer(options.clearance)
        why = next((f"{what} lies inside its inflated footprint" for what, g in fixed if guard.intersects(g)), None)
        if why is None:
            over = next((uav for uav, line in flown if guard.intersects(line)), None)
            if over is not None:
                why = (f"{over} flies over it (top {top:g} m): a 2D fence has no height and would "
                       "forbid the planned route")
        if why is not None:
            out.decisions[name] = FenceDecision(name, False, why)
            continue
        shapes = candidate_shapes(obstacle, base, zone, margin, options.circle_segments)
        if not shapes:
            out.decisions[name] = FenceDecision(name, False, "its footprint is degenerate (fewer than 3 vertices)")
            continue
        out.candidates.append(_Candidate([name], float(zone.distance(routes)), shapes))
        out.zones[name] = (base, zone)
    return out


def build_fence(plan: Plan, mission: Mission, autopilot: Autopilot,
                options: FenceOptions | None = None) -> FencePlan:
    """Fence and rally items for one vehicle of ``plan``, fitted to its fence storage (zones are the same
    for the whole fleet of one autopilot)."""
    options = options or FenceOptions()
    capacity = options.capacity or DEFAULT_CAPACITY[autopilot]
    frame = LocalFrame.of(mission.origin)

    def latlon(x: float, y: float) -> tuple[int, int]:
        g = frame.to_geodetic(np.array([x, y, 0.0]))
        return to_e7(float(g[0])), to_e7(float(g[1]))

    (bx0, by0, _), (bx1, by1, bz1) = mission.bounds.min, mission.bounds.max
    inclusion: Shape = ("polygon", ((bx0, by0), (bx0, by1), (bx1, by1), (bx1, by0)), 0.0)  # clockwise, as QGC
    found = _zones(plan, mission, options)
    inc_items, inc_bytes = shape_cost(inclusion)
    storage = None if capacity.storage_bytes is None else capacity.storage_bytes - AP_FENCE_HEADER_BYTES
    ceiling = (CEILING_PARAMETER[autopilot], bz1 - dz_of(mission))
    rally = _rally(mission, options, latlon, bz1)
    notes: list[str] = []
    if len(rally) > capacity.rally_items:
        notes.append(f"rally: {len(rally)} points do not fit the vehicle's {capacity.rally_items}: not uploaded")
        rally = []
    if inc_items > capacity.items or (storage is not None and inc_bytes > storage):
        for c in found.candidates:
            found.decisions[c.names[0]] = FenceDecision(c.names[0], False, "left unfenced: the vehicle has no room "
                                                        "for a fence")
        notes.append(f"no fence: the vehicle holds {capacity.items} fence items, the bounds alone need {inc_items}")
        return FencePlan([], rally, [found.decisions[n] for n in found.order], ceiling, capacity, 0, notes)
    items_left = capacity.items - inc_items
    bytes_left = None if storage is None else storage - inc_bytes
    need_items, need_bytes = _min_total(found.candidates)
    cands = found.candidates
    if need_items > items_left or (bytes_left is not None and need_bytes > bytes_left):
        cands = _merge_touching(cands, found.zones)
    _fit(cands, items_left, bytes_left)
    fence, used_bytes = _fence_items(cands, inclusion, latlon, capacity, mission.safety_margin, found.decisions)
    left = [c for c in cands if c.chosen < 0]
    notes.append(f"fence: {len(fence)} of {capacity.items} items" + (
        f", {used_bytes} of {capacity.storage_bytes} bytes" if capacity.storage_bytes else "")
        + (f"; {sum(len(c.names) for c in left)} obstacle(s) left unfenced for lack of room" if left else ""))
    return FencePlan(fence, rally, [found.decisions[n] for n in found.order], ceiling, capacity, used_bytes, notes)


def _fence_items(cands: list[_Candidate], inclusion: Shape, latlon: Callable[[float, float], tuple[int, int]],
                 capacity: FenceCapacity, margin: float,
                 decisions: dict[str, FenceDecision]) -> tuple[list[MissionItem], int]:
    """The fence items (the inclusion polygon, then each chosen exclusion) and the storage they use;
    every candidate's decision is recorded in ``decisions``."""

    def item(cmd: int, p1: float, xy: tuple[float, float]) -> MissionItem:
        e7 = latlon(*xy)
        return MissionItem(seq=0, frame=Frame.GLOBAL_INT, command=cmd, autocontinue=0, param1=p1, param2=0.0,
                           x=e7[0], y=e7[1], z=0.0, mission_type=MissionType.FENCE)

    polygons: list[MissionItem] = [item(Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, xy) for xy in inclusion[1]]
    circles: list[MissionItem] = []  # after every polygon, the order QGC .plan files imply
    used_bytes = AP_FENCE_HEADER_BYTES - 1 + shape_cost(inclusion)[1]
    cap_text = f"{capacity.items} items" + (f" / {capacity.storage_bytes} bytes" if capacity.storage_bytes else "")
    for c in cands:
        if c.chosen < 0:
            for name in c.names:
                decisions[name] = FenceDecision(name, False, f"left unfenced: the vehicle's fence storage ({cap_text})"
                                                " is full with the obstacles nearer the routes")
            continue
        shape = c.shapes[c.chosen]
        used_bytes += shape_cost(shape)[1]
        if shape[0] == "circle":
            circles.append(item(Cmd.NAV_FENCE_CIRCLE_EXCLUSION, shape[2], shape[1][0]))
        else:
            polygons += [item(Cmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION, len(shape[1]), xy) for xy in shape[1]]
        how = _describe(shape, c.shapes, margin)
        if len(c.names) > 1:
            how += f"; one zone with {', '.join(n for n in c.names if n != c.names[0])}"
        for name in c.names:
            decisions[name] = FenceDecision(name, True, how)
    return [it.renumbered(k) for k, it in enumerate(polygons + circles)], used_bytes


def dz_of(mission: Mission) -> float:
    return float(mission.depot.position[2])


def _rally(mission: Mission, options: FenceOptions, latlon: Callable[[float, float], tuple[int, int]],
           bz1: float) -> list[MissionItem]:
    """The depot as the rally point, ``rally_altitude`` above it (below the ceiling)."""
    rally_alt = min(options.rally_altitude, bz1 - dz_of(mission))
    x, y = latlon(*mission.depot.position[:2])
    # fence and rally items are not flown: autocontinue 0, as ArduPilot stores and .plan imports them
    return [MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Cmd.NAV_RALLY_POINT, autocontinue=0,
                        x=x, y=y, z=rally_alt, mission_type=MissionType.RALLY)]


def _min_total(cands: list[_Candidate]) -> tuple[int, int]:
    costs = [shape_cost(c.shapes[c.cheapest()]) for c in cands]
    return sum(i for i, _ in costs), sum(b for _, b in costs)


def _merge_touching(cands: list[_Candidate], zones: dict[str, tuple[BaseGeometry, BaseGeometry]]) -> list[_Candidate]:
    """Merge neighbours whose inflated outlines touch into one zone when that is cheaper and the merged
    polygon stays within the union of their margins (a route respecting the margins cannot touch it)."""
    out = sorted(cands, key=lambda c: c.distance)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                za = shapely.union_all([zones[n][1] for n in a.names])
                zb = shapely.union_all([zones[n][1] for n in b.names])
                if not za.intersects(zb):
                    continue
                base = shapely.union_all([zones[n][0] for n in a.names + b.names])
                limit = za.union(zb)
                hull = base.convex_hull
                if not isinstance(hull, Polygon) or not limit.buffer(1e-6).contains(hull):
                    continue
                shapes: list[Shape] = [("polygon", _ring(shapely.geometry.polygon.orient(hull, 1.0)), 0.0)]
                shapes += [("polygon", _ring(p), 0.0) for p in simplified_outward(base, limit)]
                cand = _Candidate(a.names + b.names, min(a.distance, b.distance), shapes)
                cheaper = shape_cost(shapes[cand.cheapest()]) < tuple(
                    x + y for x, y in zip(shape_cost(a.shapes[a.cheapest()]), shape_cost(b.shapes[b.cheapest()]),
                                          strict=True))
                if cheaper:
                    out[i] = cand
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out
