"""A UAV's time-scaled trajectory -> MISSION_ITEM_INT items for one autopilot (PX4 or ArduPilot).

Take-off at the depot, the trajectory simplified into waypoints so the straight polyline through
them stays within ``chord_tolerance`` of every trajectory sample (Douglas-Peucker with a true
point-to-segment distance), a DO_CHANGE_SPEED wherever the mean speed the plan flies between two
waypoints changes, a hold of the service time at each task (ArduCopter holds whole seconds: rounded
up), and a landing back at the depot. The predicted time of every leg under those speeds is
reported next to the planned one so an operator sees how well a mission keeps the plan's timing.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.altitude import item_writer  # relative / AMSL / ArduPilot's terrain frame
from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame, to_e7
from gcs.mavlink.items import Autopilot, Cmd, Frame, MissionItem, MissionType
from planner.model import UAV, Mission, UavPlan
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
    land_altitude: float = 1.0  # metres above the depot: the waypoints follow the trajectory down to here
    acceptance_radius: float = 2.0  # PX4 NAV_WAYPOINT param2, metres
    # PX4: a last waypoint at land_altitude right over the depot, accepted within this radius and held this
    # long, when the trajectory reaches land_altitude farther from it (see _final_approach)
    pad_acceptance_radius: float = 1.0  # = NAV_ACC_RAD (PX4_LAND_RADIUS)
    pad_hold: float = 3.0
    pad_approach_speed: float = 2.0  # m/s
    speeds: Literal["model", "mean"] = "mean"  # per leg the plan's mean, or per span from the navigation model
    keep_clearance: bool = True  # never let a chord come closer to an obstacle than margin / the trajectory

    def __post_init__(self) -> None:
        if not self.chord_tolerance > 0:
            raise ValueError("chord_tolerance must be > 0 metres")
        if self.item_limit is not None and self.item_limit < 4:
            raise ValueError("item_limit must be >= 4")
        if not self.pad_approach_speed > 0:
            raise ValueError("pad_approach_speed must be > 0 m/s")


PARAM_REAL32 = 9  # MAV_PARAM_TYPE_REAL32
PARAM_INT16 = 4  # MAV_PARAM_TYPE_INT16


@dataclass(frozen=True)
class WaypointNav:
    """An autopilot's waypoint navigation as the builder predicts it (SI units).

    Built from the parameters ``navigation_parameters`` sets on the vehicle from the UAV's limits, so the
    prediction and the vehicle use the same numbers. A span between two stops is flown as ArduCopter's
    S-curve (``AP_Math/SCurve.cpp``) or PX4's jerk-limited line follower (``FlightTaskAuto``) fly it: every
    straight segment at ``min(v, kinematic limit)`` (the speed along the track at which neither the
    horizontal nor the vertical component exceeds its own limit, ``kinematic_limit`` in
    ``AP_Math/vector3.cpp``), plus one jerk-limited start and stop, ``v / a + a / j`` seconds together
    (``2 sqrt(v / j)`` when ``a`` is not reached). ``settle`` is what a stop costs beyond that before a
    hold's timer starts, ``takeoff`` the spool-up and clearing of the ground before the climb.
    """

    speed_xy: float
    speed_up: float
    speed_down: float
    accel: float
    accel_z: float
    jerk: float
    settle: float
    takeoff: float
    land_speed: float
    land_detect: float = 0.0  # s from touching down to the land detector's "landed" (PX4; measured)
    leg_reach: bool = False  # ArduCopter: a leg's S-curve is rest to rest over its own length (see below)
    # PX4: the height of every waypoint is reached at zero vertical speed (PositionSmoothing's z speed plans a
    # stop at each target's altitude), so a climbing or descending segment takes at least its own z ramp
    z_stops: bool = False
    # PX4: pass-through waypoints are flown at most at the corner speed of FlightTaskAuto
    # (TrajectoryConstraints::computeMaxSpeedInWaypoint: sqrt(MPC_XY_TRAJ_P a r tan(alpha / 2)), alpha the angle
    # at the waypoint, r its acceptance radius); 0: no corner slow-down modelled
    corner_radius: float = 0.0

    def track_speed(self, d: NDArray[np.float64], v: float) -> NDArray[np.float64]:
        """The speed along each segment ``d`` [K, 3] (ENU deltas) when ``v`` is commanded horizontally."""
        h = np.linalg.norm(d[:, :2], axis=1)
        z = d[:, 2]
        n = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        with np.errstate(divide="ignore", invalid="ignore"):
            by_xy = np.where(h > 1e-9, min(v, self.speed_xy) * n / np.maximum(h, 1e-12), np.inf)
            vz = np.where(z > 0, self.speed_up, self.speed_down)
            by_z = np.where(np.abs(z) > 1e-9, vz * n / np.maximum(np.abs(z), 1e-12), np.inf)
        out: NDArray[np.float64] = np.minimum(by_xy, by_z)
        if self.leg_reach:
            # SCurve plans each leg from rest to rest and overlaps the next leg's start with this one's stop,
            # so a leg of length L never exceeds the v with v^2 / a + v a / j = L (its own accel + decel)
            a, j = self.accel, self.jerk
            b = a / j
            reach = 0.5 * a * (-b + np.sqrt(b * b + 4.0 * n / a))
            out = np.minimum(out, reach)
        return out

    def brake_distance(self, v_from: float, v_to: float) -> float:
        """Metres a jerk-limited deceleration from ``v_from`` to ``v_to`` takes."""
        return (v_from ** 2 - v_to ** 2) / (2.0 * self.accel) + (v_from + v_to) * self.accel / (2.0 * self.jerk)

    def ramp(self, v: float) -> float:
        """Extra seconds of one jerk-limited start from rest to ``v`` and stop (over ``L / v``)."""
        a, j = self.accel, self.jerk
        return v / a + a / j if v >= a * a / j else 2.0 * math.sqrt(v / j)

    def span_time(self, d: NDArray[np.float64], v: float) -> float:
        """Seconds from one stop to the next over the segments ``d`` at commanded speed ``v``."""
        if len(d) == 0:
            return 0.0
        lengths = np.linalg.norm(d, axis=1)
        speeds = self.track_speed(d, v)
        seconds = lengths / speeds
        if self.z_stops:
            seconds = np.maximum(seconds, self.z_times(d[:, 2]))
        return float(np.sum(seconds)) + self.ramp(float(np.max(np.minimum(speeds, v)))) + self.corner_loss(d, v)

    def corner_loss(self, d: NDArray[np.float64], v: float) -> float:
        """Seconds lost slowing to each pass-through waypoint's corner speed and back to ``v`` (PX4)."""
        if self.corner_radius <= 0.0 or len(d) < 2:
            return 0.0
        a = d[:-1, :2]
        b = d[1:, :2]
        na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        ok = (na > 1e-6) & (nb > 1e-6)
        cos_turn = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-12)
        alpha = math.pi - np.arccos(np.clip(cos_turn, -1.0, 1.0))  # the angle at the waypoint (pi: straight on)
        half = np.minimum(alpha, math.pi - 1e-6) / 2
        v_corner = np.sqrt(PX4_TRAJ_P * self.accel * self.corner_radius * np.tan(half))
        cruise = min(v, self.speed_xy)
        slow = np.clip(cruise - v_corner, 0.0, cruise)
        return float(np.sum(np.where(ok, slow * slow / (self.accel * cruise), 0.0)))

    def z_times(self, dz: NDArray[np.float64]) -> NDArray[np.float64]:
        """Seconds of each height change ``dz`` from and to a vertical stop (jerk-limited, ``accel_z``)."""
        a, j = self.accel_z, self.jerk
        vz = np.where(dz > 0, self.speed_up, self.speed_down)
        h = np.abs(dz)
        full = h >= vz * vz / a + vz * a / j
        out: NDArray[np.float64] = np.where(full, h / vz + vz / a + a / j, 2.0 * np.sqrt(h / a) + a / j)
        return np.where(h > 1e-6, out, 0.0)

    def speed_for(self, d: NDArray[np.float64], seconds: float, v_max: float) -> float:
        """The commanded speed that flies ``d`` stop to stop in ``seconds`` (the slowest such; capped)."""
        lo, hi = 0.5, max(0.5, min(v_max, self.speed_xy))
        if self.span_time(d, hi) >= seconds:
            return hi  # cannot be that fast: fly as fast as allowed
        if self.span_time(d, lo) <= seconds:
            return lo
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self.span_time(d, mid) > seconds:
                lo = mid
            else:
                hi = mid
        return hi


def navigation_parameters(uav: UAV, autopilot: Autopilot, headroom: float = 1.0, drag: float = 0.0
                          ) -> dict[str, tuple[float, int]]:
    """The autopilot parameters that make its waypoint navigation fly the UAV's limits (name -> value, type).

    The planner profiles every leg to ``max_speed`` / ``max_accel`` / climb and descent rates; the stacks'
    defaults are slower (ArduCopter WPNAV_ACCEL 2.5 m/s^2, WPNAV_SPEED_UP 2.5 m/s, WPNAV_JERK 1 m/s^3;
    PX4 MPC_ACC_HOR 3 m/s^2, MPC_Z_V_AUTO_UP 3 m/s, MPC_JERK_AUTO 4 m/s^3), so the GCS sets them and
    confirms each by PARAM_VALUE before the flight. Values are clamped to each parameter's documented range.
    ``headroom`` scales the limits: trajectory mode shapes the motion on the GCS and the vehicle's
    controller needs room above the plan to correct its errors (at the plan's own limits a vehicle that
    fell behind never catches up: seen on both stacks, 150 m behind after two minutes).
    ``drag`` (1/s, trajectory mode's ``TrajectoryOptions.drag``): PX4's tilt limit is raised (never lowered below its
    45 degree default) to what the UAV's acceleration plus the drag at its top speed need, with the headroom.
    """
    if autopilot == "ardupilot":
        return _ardupilot_parameters(uav, headroom)
    return _px4_parameters(uav, headroom, drag)


def _clamp(x: float, lo: float, hi: float, headroom: float) -> float:
    """``x`` scaled by the headroom, clamped to a parameter's documented range."""
    return float(min(max(x * headroom, lo), hi))


def _ardupilot_parameters(uav: UAV, headroom: float) -> dict[str, tuple[float, int]]:
    """ArduCopter's waypoint-navigation parameters, in centimetres (AC_WPNav.cpp parameter table)."""
    def clamp(x: float, lo: float, hi: float) -> float:
        return _clamp(x, lo, hi, headroom)

    return {
        "WPNAV_SPEED": (clamp(100 * uav.max_speed, 10, 2000), PARAM_REAL32),
        "WPNAV_ACCEL": (clamp(100 * uav.max_accel, 50, 500), PARAM_REAL32),
        "WPNAV_ACCEL_Z": (clamp(100 * uav.max_accel, 50, 500), PARAM_REAL32),
        "WPNAV_SPEED_UP": (clamp(100 * uav.max_climb_rate, 10, 1000), PARAM_REAL32),
        "WPNAV_SPEED_DN": (clamp(100 * uav.max_descent_rate, 10, 500), PARAM_REAL32),
        "WPNAV_JERK": (min(max(ARDUPILOT_JERK, 1.0), 20.0), PARAM_REAL32),
        "LAND_SPEED": (min(max(100 * LAND_SHARE * uav.max_descent_rate, 30.0), 100.0), PARAM_REAL32),
        # the position controller's own jerk shaping of GUIDED targets (default 5 m/s^3) lags a plan
        # whose acceleration steps; with headroom (trajectory mode) the GCS's trajectory is the shape
        **({"PSC_JERK_XY": (20.0, PARAM_REAL32), "PSC_JERK_Z": (20.0, PARAM_REAL32)}
           if headroom > MISSION_HEADROOM else {}),
    }


def _px4_parameters(uav: UAV, headroom: float, drag: float) -> dict[str, tuple[float, int]]:
    """PX4's multicopter position-controller and navigator parameters."""
    def clamp(x: float, lo: float, hi: float) -> float:
        return _clamp(x, lo, hi, headroom)

    return {  # each maximum before the value it bounds: PX4 clamps MPC_Z_V_AUTO_UP to MPC_Z_VEL_MAX_UP (etc.)
        "MPC_XY_VEL_MAX": (clamp(uav.max_speed, 0, 20), PARAM_REAL32),
        "MPC_XY_CRUISE": (clamp(uav.max_speed, 3, 20), PARAM_REAL32),
        "MPC_ACC_HOR_MAX": (clamp(uav.max_accel, 2, 15), PARAM_REAL32),
        "MPC_ACC_HOR": (clamp(uav.max_accel, 2, 15), PARAM_REAL32),
        "MPC_JERK_AUTO": (min(max(PX4_JERK, 1.0), 80.0), PARAM_REAL32),
        "MPC_Z_VEL_MAX_UP": (clamp(uav.max_climb_rate, 0.5, 8), PARAM_REAL32),
        "MPC_Z_V_AUTO_UP": (clamp(uav.max_climb_rate, 0.5, 8), PARAM_REAL32),
        "MPC_Z_VEL_MAX_DN": (clamp(uav.max_descent_rate, 0.5, 4), PARAM_REAL32),
        "MPC_Z_V_AUTO_DN": (clamp(uav.max_descent_rate, 0.5, 4), PARAM_REAL32),
        "MPC_TKO_SPEED": (clamp(uav.max_climb_rate, 1, 5), PARAM_REAL32),
        "MPC_LAND_SPEED": (min(max(LAND_SHARE * uav.max_descent_rate, 0.6), 1.0), PARAM_REAL32),
        # mission mode's NAV_LAND: below MPC_LAND_ALT3 (1 m) over a distance sensor PX4 descends at MPC_LAND_CRWL
        # (0.3 m/s default): SIH has one, and the last metre took 6-7 s (docs/mavlink.md)
        **({"MPC_LAND_CRWL": (min(max(LAND_SHARE * uav.max_descent_rate, 0.6), 1.0), PARAM_REAL32)}
           if headroom <= MISSION_HEADROOM else {}),
        # NAV_LAND flies to its land point at its height first only when that is farther than NAV_ACC_RAD
        # (default 10 m; nearer, it descends while it closes on it, docs/mavlink.md)
        "NAV_ACC_RAD": (PX4_LAND_RADIUS, PARAM_REAL32),
        **({"MPC_TILTMAX_AIR": (_tilt_for(uav, headroom, drag), PARAM_REAL32)} if drag > 0 else {}),
    }


def _tilt_for(uav: UAV, headroom: float, drag: float) -> float:
    """PX4's MPC_TILTMAX_AIR (degrees, 45-60) for the UAV's acceleration plus the drag at its top speed: PX4
    v1.16.0 SIH (drag 1/s) at 8 m/s needs 7.9 m/s^2 to hold its speed, 10.2 with the plan's 2.35 on top, more
    than the 9.8 of PX4's default 45 degrees (docs/mavlink.md)."""
    need = headroom * (uav.max_accel + drag * uav.max_speed) / GRAVITY
    return round(min(max(math.degrees(math.atan(need)), PX4_TILT_DEFAULT), PX4_TILT_MAX), 1)


GRAVITY = 9.80665
PX4_TILT_DEFAULT = 45.0  # MPC_TILTMAX_AIR's default, degrees
PX4_TILT_MAX = 60.0  # degrees: the most the GCS asks for


LAND_SHARE = 0.5  # of the UAV's descent rate, at most 1 m/s: the final metre of NAV_LAND (0.5 / 0.7 m/s default)
ARDUPILOT_JERK = 10.0  # m/s^3 set as WPNAV_JERK (default 1: a 10 m/s leg would spend 5 s more ramping)
PX4_JERK = 10.0  # m/s^3 set as MPC_JERK_AUTO (default 4)
PX4_LAND_RADIUS = 1.0  # m set as NAV_ACC_RAD: NAV_LAND descends from this close to the pad (waypoints have their own)


MISSION_HEADROOM = 1.1  # mission mode: the vehicle's limits this far over the UAV's (see waypoint_nav)


def waypoint_nav(uav: UAV, autopilot: Autopilot, headroom: float = MISSION_HEADROOM) -> WaypointNav:
    """The navigation model of ``autopilot`` flying with ``navigation_parameters(uav, autopilot, headroom)``.

    Mission mode sets the limits ``MISSION_HEADROOM`` over the UAV's: the plan flies its straights at the UAV's
    top speed with unlimited jerk, so at the plan's own limits the jerk-limited ramps, the vertical take-off
    and the landing can never be made up (the model predicted 2-4 % over the plan on both stacks, the
    vehicles flew 6-10 % over it). A span's speed is still the slowest that keeps the plan's time.
    """
    par = {k: v for k, (v, _) in navigation_parameters(uav, autopilot, headroom).items()}
    if autopilot == "ardupilot":
        return WaypointNav(par["WPNAV_SPEED"] / 100, par["WPNAV_SPEED_UP"] / 100, par["WPNAV_SPEED_DN"] / 100,
                           par["WPNAV_ACCEL"] / 100, par["WPNAV_ACCEL_Z"] / 100, par["WPNAV_JERK"],
                           settle=ARDUPILOT_SETTLE, takeoff=ARDUPILOT_TAKEOFF, land_speed=par["LAND_SPEED"] / 100,
                           leg_reach=True)
    return WaypointNav(par["MPC_XY_VEL_MAX"], par["MPC_Z_V_AUTO_UP"], par["MPC_Z_V_AUTO_DN"], par["MPC_ACC_HOR"],
                       PX4_ACCEL_Z, par["MPC_JERK_AUTO"], settle=PX4_SETTLE, takeoff=PX4_TAKEOFF,
                       land_speed=par["MPC_LAND_SPEED"], land_detect=PX4_LAND_DETECT, z_stops=True)


ARDUPILOT_SETTLE = 1.0  # s a stop costs before the hold timer runs (measured on 4.7.0-dev SITL)
ARDUPILOT_TAKEOFF = 1.0  # s spool-up before the take-off climb (measured)
PX4_SETTLE = 2.5  # s (measured on v1.16.0 SIH: 2.3-2.5 s more than the hold within 1 m of a task)
PX4_TAKEOFF = 1.0  # s (measured)
PX4_LAND_DETECT = 3.3  # s from touching down to PX4's landed_state ON_GROUND (measured on v1.16.0 SIH)
PX4_APPROACH_TIME = 3.0  # s at pad_approach_speed before a stop: the velocity integrator unwinds (_final_approach)
PX4_TRAJ_P = 0.5  # MPC_XY_TRAJ_P's default: the share of MPC_ACC_HOR PX4 turns a corner with
PX4_ACCEL_Z = 3.0  # m/s^2: MPC_ACC_DOWN_MAX's default (MPC_ACC_UP_MAX's is 4), not set by the GCS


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
                  options: BuildOptions | None = None, *, world: World | None = None) -> BuiltMission:
    """The mission items flying ``plan``'s trajectory on ``autopilot`` (default: the UAV's own).

    ``world``: the plan's obstacle World, built once by the caller (else built here from the mission when
    the clearance is to be kept); it keeps the chords and the autopilot's corner cutting off the obstacles.
    """
    options = options or BuildOptions()
    uav = next((u for u in mission.fleet if u.id == plan.uav), None)
    if uav is None:
        raise MissionBuildError(f"{plan.uav}: not in the mission's fleet")
    ap: Autopilot = autopilot or uav.autopilot
    limit = options.item_limit or DEFAULT_ITEM_LIMIT[ap]
    if not (options.keep_clearance and mission.obstacles):
        world = None
    elif world is None:
        world = World.from_mission(mission)
    tol = options.chord_tolerance
    for _ in range(12):
        built = _build(_Context.of(plan, mission, uav, ap, options, world), tol)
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


def _navigation_model(uav: UAV, ap: Autopilot, options: BuildOptions) -> WaypointNav:
    nav = waypoint_nav(uav, ap)
    return dataclasses.replace(nav, corner_radius=options.acceptance_radius) if ap == "px4" else nav


@dataclass(frozen=True)
class _Context:
    """What every step of one UAV's build reads: its trajectory, the frame, the depot, its navigation model."""

    plan: UavPlan
    mission: Mission
    uav: UAV
    ap: Autopilot
    options: BuildOptions
    world: World | None
    t: NDArray[np.float64]
    p: NDArray[np.float64]
    frame: LocalFrame
    depot: NDArray[np.float64]
    nav: WaypointNav

    @classmethod
    def of(cls, plan: UavPlan, mission: Mission, uav: UAV, ap: Autopilot, options: BuildOptions,
           world: World | None) -> _Context:
        traj = plan.trajectory
        if traj is None or len(traj.t) < 2:
            raise MissionBuildError(f"{plan.uav}: the plan has no sampled trajectory to build a mission from")
        return cls(plan, mission, uav, ap, options, world, np.asarray(traj.t, dtype=np.float64),
                   np.asarray(traj.position, dtype=np.float64), LocalFrame.of(mission.origin),
                   np.asarray(mission.depot.position, dtype=np.float64), _navigation_model(uav, ap, options))

    @property
    def home_z(self) -> float:
        return float(self.depot[2])

    @property
    def home(self) -> tuple[float, float, float]:
        """lat, lon, AMSL altitude of the depot."""
        lla = self.frame.to_geodetic(self.depot)
        return float(lla[0]), float(lla[1]), self.mission.origin.alt + self.home_z


@dataclass
class _Route:
    """The nav points decided from the trajectory: key nodes, waypoints and their positions."""

    takeoff_alt: float  # metres above the depot
    j0: int  # sample where the trajectory reaches the take-off height (the first waypoint's)
    j1: int  # sample where the waypoints end and NAV_LAND takes over
    nodes: list[tuple[int, int, float, str]]  # (arrive sample, leave sample, hold, task id / "depot")
    waypoints: list[tuple[int, float, str]]  # (sample, hold, task id or "")
    connector: bool  # a waypoint where the trajectory reaches take-off height away from the depot
    over_pad: bool = False  # PX4: the last waypoint is the final approach over the depot (see _final_approach)
    approach: dict[int, float] = field(default_factory=dict)  # PX4: waypoint index -> its leg's own (slow) speed
    pos: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))  # take-off point + waypoints
    leave: list[int] = field(default_factory=list)  # per nav point the sample its leg starts from


@dataclass
class _Timing:
    """Per waypoint the commanded speed and the predicted seconds of the leg to it; take-off and landing."""

    speeds: list[float]
    span_predicted: dict[int, float]
    climb: float
    landing: float


def _build(ctx: _Context, tol: float) -> BuiltMission:
    route = _route(ctx, tol)
    timing = _timing(ctx, route)
    items, predicted_segments = _items(ctx, route, timing)
    legs = _legs(ctx, route, timing, predicted_segments)
    polyline = route.pos
    followed = polyline[1:] if route.connector and len(polyline) > 2 else polyline
    deviation = polyline_deviation(ctx.p[route.j0:route.j1 + 1], followed) if route.j1 > route.j0 else 0.0
    return BuiltMission(ctx.plan.uav, ctx.ap, items, legs, polyline, tol, ctx.home, deviation)


def _route(ctx: _Context, tol: float) -> _Route:
    """Take-off: straight up over the depot to the height the trajectory has when it leaves the depot (at
    least min_takeoff_altitude); the waypoints start where the trajectory is that high. Landing: the
    waypoints follow the trajectory down to land_altitude, then NAV_LAND (which first flies level to the
    depot from rest, then descends at the stack's landing speed: kept short and low)."""
    p, home_z, options = ctx.p, ctx.home_z, ctx.options
    horiz0 = np.linalg.norm(p[:, :2] - p[0, :2], axis=1)
    i0 = max(int(np.argmax(horiz0 > tol)) - 1, 0) if np.any(horiz0 > tol) else len(p) - 1
    takeoff_alt = max(float(p[i0, 2]) - home_z, options.min_takeoff_altitude)
    stops = _find_stops(ctx.plan, ctx.mission, ctx.t, p, tol)
    first_arrival = stops[0].arrive if stops else len(p) - 1
    last_departure = stops[-1].depart if stops else 0
    high = np.flatnonzero(p[:first_arrival + 1, 2] - home_z >= takeoff_alt - 0.05)
    j0 = int(high[0]) if len(high) else first_arrival
    low = np.flatnonzero(p[last_departure:, 2] - home_z >= options.land_altitude)
    j1 = max(last_departure + int(low[-1]) if len(low) else last_departure, j0)
    nodes: list[tuple[int, int, float, str]] = [(j0, j0, 0.0, "depot")]
    nodes += [(s.arrive, s.depart, s.hold, s.task) for s in stops]
    nodes.append((max(j1, nodes[-1][1]), len(p) - 1, 0.0, "depot"))
    connector = float(np.linalg.norm(p[j0, :2] - ctx.depot[:2])) > tol
    waypoints = _waypoints(ctx, nodes, j0, connector, tol)
    over_pad, pad_speed = _final_approach(ctx, waypoints, j1, last_departure)
    slow = _reversal_approaches(ctx, waypoints, nodes)
    approach = {k: v for k, w in enumerate(waypoints) if (v := slow.get((w[0], w[2]))) is not None}
    if pad_speed is not None:
        approach[len(waypoints) - 1] = pad_speed
    route = _Route(takeoff_alt, j0, j1, nodes, waypoints, connector, over_pad, approach)
    _place(ctx, route)
    return route


def _final_approach(ctx: _Context, waypoints: list[tuple[int, float, str]], j1: int, last_departure: int
                    ) -> tuple[bool, float | None]:
    """PX4: where the trajectory reaches land_altitude away from the depot, stop at land_altitude over the depot
    and hold there (``pad_hold``) before NAV_LAND, the last leg flown at ``pad_approach_speed`` from a pass-through
    waypoint on the trajectory far enough out to brake to it and fly ``PX4_APPROACH_TIME`` at it
    (``_approach_start``). PX4 v1.16 plans its speed one waypoint ahead, takes a waypoint (or NAV_LAND's move to
    its land point) as reached inside its radius at any speed, and its SIH airframe's drag sits in its velocity
    integrator: braked from 8.8 m/s it passed the pad at 3 m/s, stopped 2.4-3.3 m past it and crept back at
    0.2-0.5 m/s for 6-10 s (docs/mavlink.md). Every chord keeps what the trajectory keeps there (else the level
    leg from where the trajectory is land_altitude up, at the span's speed). Returns whether the stop over the pad
    was added and the last leg's own speed (None: its span's)."""
    if ctx.ap != "px4" or not waypoints or waypoints[-1][2] != "depot":
        return False, None
    p, depot = ctx.p, ctx.depot
    if float(np.linalg.norm(p[j1, :2] - depot[:2])) <= ctx.options.pad_acceptance_radius:
        return False, None
    over = np.array([depot[0], depot[1], p[j1, 2]])
    start = _approach_start(ctx, j1, last_departure)
    for k in ([start] if start is not None else []) + [j1]:
        guard = _clearance_guard(ctx.world, p[k:], ctx.mission.safety_margin)
        if guard is not None and not guard(p[k], over):
            continue
        while len(waypoints) > 1 and waypoints[-2][0] >= k and not waypoints[-2][2]:
            waypoints.pop(-2)  # the pass-through waypoints the approach chord replaces
        waypoints[-1] = (k, 0.0, "")
        waypoints.append((j1, ctx.options.pad_hold, "depot"))
        return True, (_approach_speed(ctx) if k == start else None)
    return False, None


def _approach_speed(ctx: _Context) -> float:
    """The slow last leg's speed into a stop (``pad_approach_speed``, at most the cruise speed)."""
    return min(ctx.options.pad_approach_speed, ctx.nav.speed_xy)


def _last_far_enough(ctx: _Context, start: int, end: int, target: NDArray[np.float64]) -> int | None:
    """The last trajectory sample after ``start`` (up to ``end``) from which the slow leg into ``target`` fits
    horizontally: braking from the top speed to the approach speed plus ``PX4_APPROACH_TIME`` at it; or None."""
    v_app = _approach_speed(ctx)
    need = ctx.nav.brake_distance(ctx.nav.speed_xy, v_app) + v_app * PX4_APPROACH_TIME
    h = np.linalg.norm(ctx.p[start:end + 1, :2] - target[:2], axis=1)
    far = np.flatnonzero(h[1:] >= need)  # after ``start``: its waypoint is the stop before
    return start + 1 + int(far[-1]) if len(far) else None


def _approach_start(ctx: _Context, j1: int, last_departure: int) -> int | None:
    """The last trajectory sample after the last task at least the braking distance from the top speed to
    ``pad_approach_speed`` plus ``PX4_APPROACH_TIME`` at it horizontally from the depot, or None."""
    return _last_far_enough(ctx, last_departure, j1, ctx.depot)


def _reversal_approaches(ctx: _Context, waypoints: list[tuple[int, float, str]],
                         nodes: list[tuple[int, int, float, str]]) -> dict[tuple[int, str], float]:
    """PX4: a held task the route leaves backwards (a turn over 90 degrees) gets the pad's slow last leg too
    (``_final_approach``): the vehicle stopped 2.9-3.3 m past such a task, off the path both ways (the largest
    deviation of every PX4 v1.16 SIH mission flight, docs/mavlink.md). Returns (stop sample, task) -> speed."""
    out: dict[tuple[int, str], float] = {}
    if ctx.ap != "px4":
        return out
    p = ctx.p
    v_app = _approach_speed(ctx)
    departs = {n[3]: n for n in nodes}
    for i in range(len(waypoints) - 2, 0, -1):
        arrive, hold, tid = waypoints[i]
        if not tid or tid == "depot" or hold <= 0:
            continue
        before, after = p[arrive] - p[waypoints[i - 1][0]], p[waypoints[i + 1][0]] - p[departs[tid][1]]
        if float(before[:2] @ after[:2]) >= 0.0:
            continue  # not a reversal
        start = waypoints[i - 1][0] if waypoints[i - 1][2] else next(
            (n[1] for n in reversed(nodes) if n[1] < arrive), 0)  # after the previous stop
        k = _last_far_enough(ctx, start, arrive, p[arrive])
        if k is None:
            continue
        guard = _clearance_guard(ctx.world, p[k:arrive + 1], ctx.mission.safety_margin)
        if guard is not None and not guard(p[k], p[arrive]):
            continue
        while i > 0 and waypoints[i - 1][0] >= k and not waypoints[i - 1][2]:
            waypoints.pop(i - 1)
            i -= 1
        waypoints.insert(i, (k, 0.0, ""))
        out[(arrive, tid)] = v_app
    return out


def _waypoints(ctx: _Context, nodes: list[tuple[int, int, float, str]], j0: int, connector: bool, tol: float
               ) -> list[tuple[int, float, str]]:
    """Per span between key nodes the simplified trajectory (each entry: sample, hold, task id or ""),
    with the clearance the chords and the autopilot's corner cutting must keep."""
    p, world, margin = ctx.p, ctx.world, ctx.mission.safety_margin
    waypoints: list[tuple[int, float, str]] = []
    if connector:
        waypoints.append((j0, 0.0, ""))  # where the trajectory reaches take-off height
    for (_, a_dep, _, _), (b_arr, _, b_hold, b_id) in itertools.pairwise(nodes):
        span = p[a_dep:b_arr + 1].copy()
        if len(span) < 2:
            waypoints.append((b_arr, b_hold, b_id))
            continue
        keep = simplify(span, tol, _clearance_guard(world, span, margin))
        for k in keep[1:-1]:
            waypoints.append((a_dep + k, 0.0, ""))
        waypoints.append((b_arr, b_hold, b_id))
    if waypoints and waypoints[-1][0] == j0 and len(waypoints) > 1:
        waypoints.pop()
    if world is not None:
        waypoints = _corner_safe(waypoints, p, world, margin, ctx.options.acceptance_radius)
    return waypoints


def _place(ctx: _Context, route: _Route) -> None:
    """The nav points' positions (the take-off point over the depot, tasks exactly) and legs' start samples."""
    p, depot = ctx.p, ctx.depot
    first = p[route.j0].copy()
    first[:2] = depot[:2]
    first[2] = ctx.home_z + route.takeoff_alt
    pos = [first] + [p[i].copy() for i, _, _ in route.waypoints]
    tasks = {task.id: task for task in ctx.mission.tasks}
    for (_i, _, tid), q in zip(route.waypoints, pos[1:], strict=True):
        if tid and tid != "depot":
            q[:] = tasks[tid].position
    if route.over_pad:  # level over the depot at the height the trajectory reached land_altitude
        pos[-1][:2] = depot[:2]
    route.pos = np.asarray(pos)
    route.leave = [route.j0] + [next((n[1] for n in route.nodes if n[0] == i and n[3] == tid), i)
                                for i, _, tid in route.waypoints]


def _timing(ctx: _Context, route: _Route) -> _Timing:
    """Speeds: one per stop-to-stop span, the one at which the autopilot's own waypoint navigation
    (WaypointNav, with the parameters the GCS sets) flies the span in the plan's time (or, with
    ``speeds="mean"``, the plan's mean speed per leg); the predicted time of every leg under them."""
    waypoints = route.waypoints
    speeds = [0.0] * len(waypoints)
    span_predicted: dict[int, float] = {}  # waypoint index -> predicted seconds of the leg to it
    climb, landing = _climb_and_landing(ctx, route)
    first = 0
    for k_end in [k for k, w in enumerate(waypoints) if w[1] > 0 or k == len(waypoints) - 1]:
        _time_span(ctx, route, (first, k_end), (climb, landing), speeds, span_predicted)
        first = k_end + 1
    return _Timing(speeds, span_predicted, climb, landing)


def _climb_and_landing(ctx: _Context, route: _Route) -> tuple[float, float]:
    """Predicted seconds of the vertical take-off and of NAV_LAND from the last nav point: level to the
    depot (none over the pad), then down."""
    nav, depot, last = ctx.nav, ctx.depot, route.pos[-1]
    climb = nav.takeoff + route.takeoff_alt / nav.speed_up + nav.ramp(nav.speed_up) / 2
    landing = (max(float(last[2]) - ctx.home_z, 0.0) / nav.land_speed + nav.land_detect
               + nav.span_time(np.array([[*(depot[:2] - last[:2]), 0.0]]), nav.speed_xy))
    return climb, landing


def _planned_leg(ctx: _Context, route: _Route, k: int) -> float:
    """The plan's seconds for the leg to waypoint k (the approach over the pad: its final descent's)."""
    t, leave = ctx.t, route.leave
    if route.over_pad and k == len(route.waypoints) - 1:
        return max(float(t[-1] - t[leave[k]]), 1e-3)
    return max(float(t[route.waypoints[k][0]] - t[leave[k]]), 1e-3)


def _approach_time(ctx: _Context, route: _Route, k: int) -> float:
    """PX4's slow last legs into the pad and reversing stops (their own DO_CHANGE_SPEED), not part of the span's
    speed: braked from the top speed (the span's ramp's stop), the rest at the approach speed, its own stop."""
    nav, pts = ctx.nav, route.pos
    v_app = route.approach[k]
    rest = float(np.linalg.norm(pts[k + 1] - pts[k])) - nav.brake_distance(nav.speed_xy, v_app)
    return max(rest, 0.0) / v_app + nav.ramp(v_app) / 2


def _span_budget(ctx: _Context, route: _Route, span: tuple[int, int], climb_landing: tuple[float, float],
                 approach: float) -> float:
    """The plan's seconds for the span's flight at its speed: what the vehicle spends beyond the plan around
    the span is made up for on it (the stop's settling, a hold rounded up to whole seconds, the vertical
    take-off and the landing)."""
    t, nav, waypoints = ctx.t, ctx.nav, route.waypoints
    (first, k_end), (climb, landing) = span, climb_landing
    planned_span = float(t[waypoints[k_end][0]] - t[route.leave[first]])
    planned_span -= nav.settle + _hold_seconds(waypoints[k_end][1], ctx.ap) - waypoints[k_end][1]
    if first == 0:
        planned_span -= climb - float(t[route.j0] - t[0])
    planned_span -= approach
    if k_end == len(waypoints) - 1:
        planned_span -= landing - float(t[-1] - t[route.j1])
        if route.over_pad:  # the hold over the pad is the vehicle's, not the plan's
            planned_span -= waypoints[k_end][1]
    return max(planned_span, 1e-3)


def _time_span(ctx: _Context, route: _Route, span: tuple[int, int], climb_landing: tuple[float, float],
               speeds: list[float], span_predicted: dict[int, float]) -> None:
    """The speed of one stop-to-stop span (waypoints ``first..k_end``) into ``speeds`` and its legs' predicted
    seconds into ``span_predicted``."""
    nav, pts = ctx.nav, route.pos
    first, k_end = span
    own = k_end in route.approach  # the last leg is flown at its own speed
    approach = _approach_time(ctx, route, k_end) if own else 0.0
    d = np.diff(pts[first:k_end + (1 if own else 2)], axis=0)
    planned_span = _span_budget(ctx, route, span, climb_landing, approach)
    v = nav.speed_for(d, planned_span, nav.speed_xy) if len(d) else nav.speed_xy
    if ctx.options.speeds == "model":
        speeds[first:k_end + 1] = [v] * (k_end + 1 - first)
    else:  # the plan's mean speed between consecutive nav points
        for k in range(first, k_end + 1):
            speeds[k] = min(max(float(np.linalg.norm(pts[k + 1] - pts[k])) / _planned_leg(ctx, route, k), 0.5),
                            ctx.uav.max_speed)
        v = max(speeds[first:k_end + 1])
    total = nav.span_time(d, v) + nav.settle
    shared = range(first, k_end + 1)
    if own:
        speeds[k_end] = route.approach[k_end]
        span_predicted[k_end] = approach + nav.settle
        total -= nav.settle
        shared = range(first, k_end)
    # the span's predicted time shared among its waypoints as the plan shares its time (a task
    # flown through without a hold ends a leg but not a span)
    dts = [_planned_leg(ctx, route, k) for k in shared]
    for k, dt_k in zip(shared, dts, strict=True):
        span_predicted[k] = total * dt_k / sum(dts)


def _items(ctx: _Context, route: _Route, timing: _Timing) -> tuple[list[MissionItem], list[float]]:
    """The MISSION_ITEM_INTs (home on ArduPilot, take-off, waypoints with holds and speed changes, land) and
    per waypoint the predicted seconds of its leg with its hold."""
    ap, options, frame, home_z, home = ctx.ap, ctx.options, ctx.frame, ctx.home_z, ctx.home
    pos, waypoints = route.pos, route.waypoints
    lat_lon = frame.to_geodetic(pos)
    yaw = float("nan") if ap == "px4" else 0.0
    items: list[MissionItem] = []

    def add_raw(cmd: int, frame_: int, params: tuple[float, float, float, float], xyz: tuple[int, int, float]) -> None:
        items.append(MissionItem(seq=len(items), frame=frame_, command=cmd, param1=params[0], param2=params[1],
                                 param3=params[2], param4=params[3], x=xyz[0], y=xyz[1], z=xyz[2],
                                 mission_type=MissionType.MISSION))

    f_nav, alt, add = item_writer(options.altitude_frame, ctx.mission, ap, frame, home_z, add_raw)

    home_xy = (to_e7(home[0]), to_e7(home[1]))
    if ap == "ardupilot":
        add(Cmd.NAV_WAYPOINT, Frame.GLOBAL, (0, 0, 0, 0), (*home_xy, home[2]))  # seq 0: home
    add(Cmd.NAV_TAKEOFF, f_nav, (0, 0, 0, yaw), (*home_xy, alt(home_z + route.takeoff_alt)))
    current_speed = -1.0
    predicted_segments: list[float] = []

    def change_speed(v: float) -> None:
        nonlocal current_speed
        if abs(v - current_speed) > options.speed_step:
            add(Cmd.DO_CHANGE_SPEED, Frame.MISSION, (1, round(v, 2), -1, 0), (0, 0, 0.0))
            current_speed = round(v, 2)

    for k, (_, hold, tid) in enumerate(waypoints):
        if ap == "px4":  # PX4 runs a DO item when the mission reaches it: before the leg it is for
            change_speed(timing.speeds[k])
        hold_s = _hold_seconds(hold, ap)
        xyz = (to_e7(float(lat_lon[k + 1][0])), to_e7(float(lat_lon[k + 1][1])), alt(float(pos[k + 1][2])))
        cmd, params = _waypoint_command(ctx, route, k, hold_s, tid)
        add(cmd, f_nav, params, xyz)
        if ap == "ardupilot":  # ArduPilot runs the DO items after a nav item as soon as that item starts
            change_speed(timing.speeds[k])
        predicted_segments.append(timing.span_predicted.get(k, 0.0) + hold_s)
    add(Cmd.NAV_LAND, f_nav, (0, 0, 0, yaw), (*home_xy, alt(home_z)))
    return items, predicted_segments



def _waypoint_command(ctx: _Context, route: _Route, k: int, hold_s: float, tid: str
                      ) -> tuple[Cmd, tuple[float, float, float, float]]:
    """Waypoint k's nav command and its params: the stop over the pad held and accepted close, the last
    waypoint otherwise not held, on ArduPilot with splines asked a spline through every non-task point."""
    ap, options = ctx.ap, ctx.options
    yaw = float("nan") if ap == "px4" else 0.0
    accept = options.acceptance_radius if ap == "px4" else 0.0
    if k == len(route.waypoints) - 1:
        if route.over_pad:
            return Cmd.NAV_WAYPOINT, (hold_s, options.pad_acceptance_radius, 0, yaw)
        return Cmd.NAV_WAYPOINT, (0, accept, 0, yaw)
    spline = options.splines and ap == "ardupilot"
    return (Cmd.NAV_SPLINE_WAYPOINT if spline and not tid else Cmd.NAV_WAYPOINT), (hold_s, accept, 0, yaw)


def _legs(ctx: _Context, route: _Route, timing: _Timing, predicted_segments: list[float]) -> list[LegTiming]:
    """Per node-to-node leg: planned from the trajectory's own clock, predicted by the navigation model."""
    t, nodes, waypoints = ctx.t, route.nodes, route.waypoints
    legs: list[LegTiming] = []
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
            planned += float(t[route.j0] - t[0])
            predicted += timing.climb
        if n_to is nodes[-1]:
            planned += float(t[-1] - t[n_to[0]])
            predicted += timing.landing
        legs.append(LegTiming(n_from[3], n_to[3], planned, predicted, _hold_seconds(n_to[2], ctx.ap)))
    return legs
