"""A UAV's time-scaled trajectory -> MISSION_ITEM_INT items for one autopilot (PX4 or ArduPilot).

Take-off at the depot, the trajectory simplified into waypoints so the straight polyline through
them stays within ``chord_tolerance`` of every trajectory sample (Douglas-Peucker with a true
point-to-segment distance), a DO_CHANGE_SPEED wherever the mean speed the plan flies between two
waypoints changes, a hold of the service time at each task (ArduCopter holds whole seconds: rounded
up), and a landing back at the depot. The predicted time of every leg under those speeds is
reported next to the planned one so an operator sees how well a mission keeps the plan's timing.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame, to_e7
from gcs.mavlink.items import Autopilot, Cmd, Frame, MissionItem, MissionType
from planner.model import Mission, UavPlan
from planner.world.world import World

DEFAULT_ITEM_LIMIT: dict[str, int] = {"px4": 2000, "ardupilot": 650}


class MissionBuildError(ValueError):
    """A plan that cannot become a mission (names the UAV and the reason)."""


class MissionTooLarge(MissionBuildError):
    """More items than the vehicle holds."""


@dataclass(frozen=True)
class BuildOptions:
    """How trajectories become mission items."""

    chord_tolerance: float = 1.0  # metres between the waypoint polyline and the trajectory
    altitude_frame: AltitudeFrame = AltitudeFrame.RELATIVE
    item_limit: int | None = None  # None: the autopilot's default (PX4 2000, ArduPilot 650)
    thin_to_fit: bool = False  # over the limit: retry with doubled tolerances instead of refusing
    splines: bool = False  # ArduCopter only: NAV_SPLINE_WAYPOINT for the pass-through waypoints
    speed_step: float = 0.25  # m/s: a DO_CHANGE_SPEED only where the speed changes by more
    min_takeoff_altitude: float = 2.5  # metres above the depot
    acceptance_radius: float = 2.0  # PX4 NAV_WAYPOINT param2, metres
    keep_clearance: bool = True  # never let a chord come closer to an obstacle than margin / the trajectory

    def __post_init__(self) -> None:
        if not self.chord_tolerance > 0:
            raise ValueError("chord_tolerance must be > 0 metres")
        if self.item_limit is not None and self.item_limit < 4:
            raise ValueError("item_limit must be >= 4")


@dataclass(frozen=True)
class LegTiming:
    """Planned versus predicted time of one node-to-node leg (flight + the hold at its end)."""

    from_: str
    to: str
    planned: float
    predicted: float
    hold: float


@dataclass
class BuiltMission:
    """The mission items of one UAV and what was decided building them."""

    uav: str
    autopilot: Autopilot
    items: list[MissionItem]
    legs: list[LegTiming]
    waypoints: NDArray[np.float64]  # [K, 3] local ENU of the flown nav points, take-off to landing
    chord_tolerance: float
    home: tuple[float, float, float]  # lat, lon, AMSL alt of the depot
    max_deviation: float  # metres, the worst sample-to-polyline distance achieved
    notes: list[str] = field(default_factory=list)

    @property
    def planned_duration(self) -> float:
        return sum(leg.planned for leg in self.legs)

    @property
    def predicted_duration(self) -> float:
        return sum(leg.predicted for leg in self.legs)


def point_segment_distance(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
                           ) -> NDArray[np.float64]:
    """Distances of points ``p`` [N, 3] to the segment a-b (not the infinite line)."""
    ab = b - a
    denom = float(ab @ ab)
    if denom < 1e-18:
        d: NDArray[np.float64] = np.linalg.norm(p - a, axis=1)
        return d
    s = np.clip((p - a) @ ab / denom, 0.0, 1.0)
    closest = a + s[:, None] * ab
    out: NDArray[np.float64] = np.linalg.norm(p - closest, axis=1)
    return out


def simplify(points: NDArray[np.float64], tolerance: float,
             segment_ok: Callable[[NDArray[np.float64], NDArray[np.float64]], bool] | None = None) -> list[int]:
    """Indices of ``points`` kept by Douglas-Peucker with point-to-segment distances (ends always kept).

    ``segment_ok(a, b)`` may veto a chord (e.g. one that cuts closer to an obstacle than the
    trajectory does): such a chord is split at its farthest sample like one outside the tolerance.
    """
    n = len(points)
    if n <= 2:
        return list(range(n))
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        d = point_segment_distance(points[i + 1:j], points[i], points[j])
        k = int(np.argmax(d))
        if d[k] > tolerance or (segment_ok is not None and not segment_ok(points[i], points[j])):
            m = i + 1 + k
            keep[m] = True
            stack.append((i, m))
            stack.append((m, j))
    return [int(k) for k in np.flatnonzero(keep)]


def polyline_deviation(samples: NDArray[np.float64], poly: NDArray[np.float64]) -> float:
    """The largest distance from any sample to the polyline (true chord distance)."""
    if len(poly) == 1:
        return float(np.max(np.linalg.norm(samples - poly[0], axis=1)))
    best = np.full(len(samples), np.inf)
    for a, b in itertools.pairwise(poly):
        best = np.minimum(best, point_segment_distance(samples, a, b))
    return float(np.max(best))


@dataclass
class _Stop:
    """A task on the trajectory: where it arrives and leaves (sample indices) and its hold."""

    task: str
    arrive: int
    depart: int
    hold: float


def _find_stops(plan: UavPlan, mission: Mission, t: NDArray[np.float64], p: NDArray[np.float64],
                tol: float) -> list[_Stop]:
    tasks = {task.id: task for task in mission.tasks}
    # the hover at each task: the plan's own (service + any deconfliction hold) where its legs say it
    holds = {leg.to: leg.hold for leg in plan.legs if "hold" in leg.model_fields_set}
    stops: list[_Stop] = []
    start = 0
    for tid in plan.tasks:
        if tid not in tasks:
            raise MissionBuildError(f"{plan.uav}: task {tid!r} of the plan is not in the mission")
        target = np.asarray(tasks[tid].position, dtype=np.float64)
        d = np.linalg.norm(p[start:] - target, axis=1)
        near = np.flatnonzero(d <= max(tol, 0.5))
        if len(near) == 0:
            raise MissionBuildError(
                f"{plan.uav}: the trajectory never reaches task {tid} (closest {float(d.min()):.1f} m)")
        k = int(near[0])
        while k + 1 < len(d) and d[k + 1] < d[k]:
            k += 1
        arrive = start + k
        depart = arrive
        while depart + 1 < len(p) and float(np.linalg.norm(p[depart + 1] - p[arrive])) < 0.05:
            depart += 1
        stops.append(_Stop(tid, arrive, depart, holds.get(tid, tasks[tid].service_time)))
        start = depart
    return stops


def _clearance_guard(world: World | None, span: NDArray[np.float64], margin: float
                     ) -> Callable[[NDArray[np.float64], NDArray[np.float64]], bool] | None:
    """A chord veto: the chord must keep the safety margin, or what the trajectory itself keeps there."""
    if world is None or len(span) < 3:
        return None
    need = min(margin, float(world.clearance(span).min())) - 1e-3
    if need <= 0.0:
        return None  # the trajectory itself touches an obstacle: nothing to keep

    def ok(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        return bool(world.segment_is_clear(a[None, :], b[None, :], need)[0])

    return ok


def _flown_corners(points: NDArray[np.float64], stops: NDArray[np.bool_], radius: float) -> NDArray[np.float64]:
    """Where a vehicle that switches to the next waypoint within ``radius`` of a pass-through one flies.

    After switching at F_k it heads straight for W_k+1 and switches again ``radius`` before it, so
    the flown path is F_0 -> F_1 -> ... with F_k+1 = W_k+1 - radius * unit(W_k+1 - F_k) (stops: F = W).
    """
    flown = [points[0]]
    for k in range(1, len(points)):
        w = points[k]
        d = w - flown[-1]
        n = float(np.linalg.norm(d))
        flown.append(w if stops[k] or n <= radius else w - d * (radius / n))
    return np.asarray(flown)


def _corner_safe(waypoints: list[tuple[int, float, str]], p: NDArray[np.float64], world: World, margin: float,
                 radius: float) -> list[tuple[int, float, str]]:
    """Add trajectory samples as waypoints until the corner-cutting flight keeps the clearance it must.

    Autopilots round pass-through corners inside the acceptance radius; next to an obstacle that can
    cut into the margin even when the waypoint chords keep it. Denser waypoints make the turns gentler.
    """
    for _ in range(20):
        idx = np.array([w[0] for w in waypoints])
        pts = p[idx]
        stops = np.array([w[1] > 0 or k == len(waypoints) - 1 for k, w in enumerate(waypoints)])
        flown = _flown_corners(pts, stops, radius)
        need = np.minimum(margin, world.clearance(pts)) - 1e-3
        need = np.minimum(need[:-1], need[1:])
        ok = world.segment_is_clear(flown[:-1], flown[1:], np.maximum(need, 0.0)) | (need <= 0.0)
        bad = [k for k in np.flatnonzero(~ok) if idx[k + 1] - idx[k] >= 2]
        if not bad:
            return waypoints
        for k in sorted(bad, reverse=True):
            waypoints.insert(int(k) + 1, ((int(idx[k]) + int(idx[k + 1])) // 2, 0.0, ""))
    return waypoints


def _hold_seconds(hold: float, autopilot: Autopilot) -> float:
    return float(math.ceil(hold - 1e-9)) if autopilot == "ardupilot" else hold


def build_mission(plan: UavPlan, mission: Mission, autopilot: Autopilot | None = None,
                  options: BuildOptions | None = None) -> BuiltMission:
    """The mission items flying ``plan``'s trajectory on ``autopilot`` (default: the UAV's own)."""
    options = options or BuildOptions()
    uav = next((u for u in mission.fleet if u.id == plan.uav), None)
    if uav is None:
        raise MissionBuildError(f"{plan.uav}: not in the mission's fleet")
    ap: Autopilot = autopilot or uav.autopilot
    limit = options.item_limit or DEFAULT_ITEM_LIMIT[ap]
    tol = options.chord_tolerance
    for _ in range(12):
        built = _build(plan, mission, ap, options, tol)
        if len(built.items) <= limit:
            if tol != options.chord_tolerance:
                built.notes.append(f"thinned to fit {limit} items: chord tolerance {tol:g} m "
                                   f"instead of {options.chord_tolerance:g} m")
            return built
        if not options.thin_to_fit:
            raise MissionTooLarge(
                f"{plan.uav}: the mission needs {len(built.items)} items but the vehicle holds at most {limit} "
                f"(chord tolerance {tol:g} m); raise the item limit or the tolerance, or allow thinning")
        tol *= 2.0
    raise MissionTooLarge(f"{plan.uav}: cannot thin the mission under {limit} items")


def _build(plan: UavPlan, mission: Mission, ap: Autopilot, options: BuildOptions, tol: float) -> BuiltMission:
    traj = plan.trajectory
    if traj is None or len(traj.t) < 2:
        raise MissionBuildError(f"{plan.uav}: the plan has no sampled trajectory to build a mission from")
    t = np.asarray(traj.t, dtype=np.float64)
    p = np.asarray(traj.position, dtype=np.float64)
    frame = LocalFrame.of(mission.origin)
    uav_speed = next(u.max_speed for u in mission.fleet if u.id == plan.uav)
    depot = np.asarray(mission.depot.position, dtype=np.float64)
    home_z = float(depot[2])
    home_lla = frame.to_geodetic(depot)
    home = (float(home_lla[0]), float(home_lla[1]), mission.origin.alt + home_z)

    # take-off: straight up over the depot to the height the trajectory has when it leaves the depot
    # (at least min_takeoff_altitude); the waypoints start where the trajectory is that high.
    # Landing: the waypoints follow the trajectory down to min_takeoff_altitude, then NAV_LAND.
    horiz0 = np.linalg.norm(p[:, :2] - p[0, :2], axis=1)
    i0 = max(int(np.argmax(horiz0 > tol)) - 1, 0) if np.any(horiz0 > tol) else len(p) - 1
    takeoff_alt = max(float(p[i0, 2]) - home_z, options.min_takeoff_altitude)
    stops = _find_stops(plan, mission, t, p, tol)
    world = World.from_mission(mission) if options.keep_clearance and mission.obstacles else None
    first_arrival = stops[0].arrive if stops else len(p) - 1
    last_departure = stops[-1].depart if stops else 0
    high = np.flatnonzero(p[:first_arrival + 1, 2] - home_z >= takeoff_alt - 0.05)
    j0 = int(high[0]) if len(high) else first_arrival
    low = np.flatnonzero(p[last_departure:, 2] - home_z >= options.min_takeoff_altitude)
    j1 = last_departure + int(low[-1]) if len(low) else last_departure
    j1 = max(j1, j0)

    # ordered key points: (sample index where we arrive, sample index we leave from, hold, task id)
    nodes: list[tuple[int, int, float, str]] = [(j0, j0, 0.0, "depot")]
    nodes += [(s.arrive, s.depart, s.hold, s.task) for s in stops]
    nodes.append((max(j1, nodes[-1][1]), len(p) - 1, 0.0, "depot"))

    # waypoints: per span between key points, simplified; each entry (sample index, hold, task or "")
    waypoints: list[tuple[int, float, str]] = []
    connector = float(np.linalg.norm(p[j0, :2] - depot[:2])) > tol
    if connector:
        waypoints.append((j0, 0.0, ""))  # where the trajectory reaches take-off height
    for (_, a_dep, _, _), (b_arr, _, b_hold, b_id) in itertools.pairwise(nodes):
        span = p[a_dep:b_arr + 1].copy()
        if len(span) < 2:
            waypoints.append((b_arr, b_hold, b_id))
            continue
        keep = simplify(span, tol, _clearance_guard(world, span, mission.safety_margin))
        for k in keep[1:-1]:
            waypoints.append((a_dep + k, 0.0, ""))
        waypoints.append((b_arr, b_hold, b_id))
    if waypoints and waypoints[-1][0] == j0 and len(waypoints) > 1:
        waypoints.pop()
    if world is not None:
        waypoints = _corner_safe(waypoints, p, world, mission.safety_margin, options.acceptance_radius)

    # speeds: the plan's mean speed between consecutive nav points
    pos = [p[j0].copy()]
    pos[0][:2] = depot[:2]
    pos[0][2] = home_z + takeoff_alt
    pos += [p[i].copy() for i, _, _ in waypoints]
    for (_i, _, tid), q in zip(waypoints, pos[1:], strict=True):
        if tid and tid != "depot":
            q[:] = next(task.position for task in mission.tasks if task.id == tid)
    leave = [j0] + [next((n[1] for n in nodes if n[0] == i and n[3] == tid), i) for i, _, tid in waypoints]
    speeds: list[float] = []
    for k in range(len(waypoints)):
        i_from, i_to = leave[k], waypoints[k][0]
        dist = float(np.linalg.norm(pos[k + 1] - pos[k]))
        dt = max(float(t[i_to] - t[i_from]), 1e-3)
        speeds.append(min(max(dist / dt, 0.5), uav_speed))

    lat_lon = frame.to_geodetic(np.asarray(pos))
    nan = float("nan")
    yaw = nan if ap == "px4" else 0.0
    items: list[MissionItem] = []

    def add(cmd: int, frame_: int, params: tuple[float, float, float, float], xyz: tuple[int, int, float]) -> None:
        items.append(MissionItem(seq=len(items), frame=frame_, command=cmd, param1=params[0], param2=params[1],
                                 param3=params[2], param4=params[3], x=xyz[0], y=xyz[1], z=xyz[2],
                                 mission_type=MissionType.MISSION))

    alt_frame = options.altitude_frame
    f_nav = alt_frame.mav_frame

    def alt(z_local: float) -> float:
        return frame.altitude(z_local, home_z, alt_frame)

    home_xy = (to_e7(home[0]), to_e7(home[1]))
    if ap == "ardupilot":
        add(Cmd.NAV_WAYPOINT, Frame.GLOBAL, (0, 0, 0, 0), (*home_xy, home[2]))  # seq 0: home
    add(Cmd.NAV_TAKEOFF, f_nav, (0, 0, 0, yaw), (*home_xy, alt(home_z + takeoff_alt)))
    current_speed = -1.0
    spline = options.splines and ap == "ardupilot"
    accept = options.acceptance_radius if ap == "px4" else 0.0
    predicted_segments: list[float] = []
    for k, (_, hold, tid) in enumerate(waypoints):
        v = speeds[k]
        if abs(v - current_speed) > options.speed_step:
            add(Cmd.DO_CHANGE_SPEED, Frame.MISSION, (1, round(v, 2), -1, 0), (0, 0, 0.0))
            current_speed = round(v, 2)
        last = k == len(waypoints) - 1
        hold_s = _hold_seconds(hold, ap)
        xyz = (to_e7(float(lat_lon[k + 1][0])), to_e7(float(lat_lon[k + 1][1])), alt(float(pos[k + 1][2])))
        if last:
            add(Cmd.NAV_WAYPOINT, f_nav, (0, accept, 0, yaw), xyz)
        else:
            cmd = Cmd.NAV_SPLINE_WAYPOINT if spline and not tid else Cmd.NAV_WAYPOINT
            add(cmd, f_nav, (hold_s, accept, 0, yaw), xyz)
        predicted_segments.append(float(np.linalg.norm(pos[k + 1] - pos[k])) / current_speed + hold_s)
    add(Cmd.NAV_LAND, f_nav, (0, 0, 0, yaw), (*home_xy, alt(home_z)))

    # per-leg timing: planned from the trajectory's own clock, predicted from the emitted speeds
    legs: list[LegTiming] = []
    climb = takeoff_alt / 3.0
    seg = 0
    for n_from, n_to in itertools.pairwise(nodes):
        planned = float(t[n_to[0]] - t[n_from[1]]) + n_to[2]
        predicted = 0.0
        while seg < len(waypoints):
            predicted += predicted_segments[seg]
            seg += 1
            if waypoints[seg - 1][2]:
                break
        if n_from[3] == "depot" and n_from is nodes[0]:
            planned += float(t[j0] - t[0])
            predicted += climb
        if n_to is nodes[-1]:
            planned += float(t[-1] - t[n_to[0]])
            predicted += max(float(p[j1, 2]) - home_z, 0.0) / 1.5
        legs.append(LegTiming(n_from[3], n_to[3], planned, predicted, _hold_seconds(n_to[2], ap)))

    polyline = np.asarray(pos)
    followed = polyline[1:] if connector and len(polyline) > 2 else polyline
    deviation = polyline_deviation(p[j0:j1 + 1], followed) if j1 > j0 else 0.0
    return BuiltMission(plan.uav, ap, items, legs, polyline, tol, home, deviation)
