"""Geofence and rally items: the area as an inclusion polygon, safe obstacles as exclusion zones, the depot
as a rally point.

Autopilot fences are 2D footprints without a height, so an exclusion zone over an obstacle that some
UAV legitimately flies over (or whose inflated footprint holds the depot or a task) would contradict
the plan and trigger a breach mid-mission. Such obstacles are not fenced, and the report says why.
"""

from __future__ import annotations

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
class FenceOptions:
    rally_altitude: float = 30.0  # metres above the depot
    clearance: float = 1.0  # extra metres between a fence and any flown path (the chord tolerance)
    circle_segments: int = 0  # >0: cylinders as polygons instead of circles (autopilots without circles)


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

    @property
    def fenced(self) -> list[str]:
        return [d.obstacle for d in self.decisions if d.fenced]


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


def build_fence(plan: Plan, mission: Mission, autopilot: Autopilot,
                options: FenceOptions | None = None) -> FencePlan:
    """Fence and rally items for one vehicle of ``plan`` (the zones are the same for the whole fleet)."""
    options = options or FenceOptions()
    frame = LocalFrame.of(mission.origin)
    margin = mission.safety_margin

    def latlon(x: float, y: float) -> tuple[int, int]:
        g = frame.to_geodetic(np.array([x, y, 0.0]))
        return to_e7(float(g[0])), to_e7(float(g[1]))

    polygons: list[MissionItem] = []
    circles: list[MissionItem] = []  # after every polygon, the order QGC .plan files imply

    def add(cmd: int, p1: float, p2: float, xy: tuple[int, int]) -> None:
        out = circles if cmd in (Cmd.NAV_FENCE_CIRCLE_EXCLUSION, Cmd.NAV_FENCE_CIRCLE_INCLUSION) else polygons
        out.append(MissionItem(seq=0, frame=Frame.GLOBAL_INT, command=cmd, autocontinue=0, param1=p1, param2=p2,
                               x=xy[0], y=xy[1], z=0.0, mission_type=MissionType.FENCE))

    (bx0, by0, _), (bx1, by1, bz1) = mission.bounds.min, mission.bounds.max
    for x, y in ((bx0, by0), (bx0, by1), (bx1, by1), (bx1, by0)):  # clockwise, as QGC writes them
        add(Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, 0, latlon(x, y))

    # everything flown: trajectories, the straight legs between their samples, depot and tasks
    flown: list[tuple[str, BaseGeometry]] = []
    for up in plan.uavs:
        if up.trajectory is not None and len(up.trajectory.position) >= 2:
            flown.append((up.uav, LineString([q[:2] for q in up.trajectory.position])))
        for leg in up.legs:
            if len(leg.raw_path) >= 2:
                flown.append((up.uav, LineString([q[:2] for q in leg.raw_path])))
    fixed = [("the depot", Point(mission.depot.position[:2]))]
    fixed += [(f"task {t.id}", Point(t.position[:2])) for t in mission.tasks]

    decisions: list[FenceDecision] = []
    for k, obstacle in enumerate(mission.obstacles):
        name = obstacle_name(obstacle, k)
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
            decisions.append(FenceDecision(name, False, why))
            continue
        if isinstance(obstacle, CylinderObstacle) and options.circle_segments <= 0:
            r = obstacle.radius + margin
            add(Cmd.NAV_FENCE_CIRCLE_EXCLUSION, r, 0, latlon(*obstacle.center))
            decisions.append(FenceDecision(name, True, f"exclusion circle, radius {r:g} m (margin {margin:g} m)"))
            continue
        if isinstance(obstacle, CylinderObstacle):
            zone = Point(obstacle.center).buffer(obstacle.radius + margin, options.circle_segments)
            zone = zone.buffer(0.0)
        poly = zone if isinstance(zone, Polygon) else zone.convex_hull
        ring = list(poly.exterior.coords)[:-1]
        if len(ring) < 3:
            decisions.append(FenceDecision(name, False, "its footprint is degenerate (fewer than 3 vertices)"))
            continue
        for x, y in ring:
            add(Cmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION, len(ring), 0, latlon(x, y))
        decisions.append(FenceDecision(name, True, f"exclusion polygon, {len(ring)} vertices (margin {margin:g} m)"))

    fence = [it.renumbered(k) for k, it in enumerate(polygons + circles)]
    dz = mission.depot.position[2]
    rally_alt = min(options.rally_altitude, bz1 - dz)
    # fence and rally items are not flown: autocontinue 0, as ArduPilot stores and .plan imports them
    rally = [MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Cmd.NAV_RALLY_POINT, autocontinue=0,
                         x=latlon(*mission.depot.position[:2])[0], y=latlon(*mission.depot.position[:2])[1],
                         z=rally_alt, mission_type=MissionType.RALLY)]
    return FencePlan(fence, rally, decisions, (CEILING_PARAMETER[autopilot], bz1 - dz))
