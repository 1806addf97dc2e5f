"""Flights on real SITL autopilots, judged from the vehicle's own telemetry.

``Recorder`` reads GLOBAL_POSITION_INT and HEARTBEAT on a second link of the vehicle (not the GCS's
link), stamped with the vehicle's own ``time_boot_ms`` (simulated time: honest under load, where the
GCS's wall clock is not). ``judge_mission`` / ``judge_trajectory`` are the checks of issue 12 on that
log; they return what was measured so the tests and ``bench/sitl_flight.py`` report the same figures.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.builder import BuildOptions
from gcs.mavlink.fly import (
    TrajectoryOptions,
    connect,
    fly_trajectories,
    offboard_loss_time,
    sample,
    start_fleet_missions,
)
from gcs.mavlink.geodesy import LocalFrame
from gcs.mavlink.upload import UploadOptions, VehicleLink, upload_fleet
from planner.model import Mission, Plan, Trajectory, UavPlan
from planner.pipeline import plan_mission
from planner.scenarios import generate
from planner.world.world import World
from sitl_mocks.sitl import Autopilot, SitlFleet, SitlVehicle


@dataclass
class Sample:
    t: float  # the vehicle's time_boot_ms / 1000 (simulated seconds)
    lat: float
    lon: float
    rel: float  # metres above home
    airborne: bool  # by the vehicle's own judgement (see samples_of)


def samples_of(vehicle: SitlVehicle) -> list[Sample]:
    """The vehicle's own GLOBAL_POSITION_INT on the harness's link, each marked airborne by the vehicle's own
    land detector (EXTENDED_SYS_STATE.landed_state in air / taking off / landing) where it reports one,
    else by the armed flag of the last HEARTBEAT and the height (PX4 v1.16.0's height on the ground is off
    by up to 0.6 m either way, so a height threshold alone calls it airborne on the pad)."""
    out: list[Sample] = []
    armed = False
    landed_state: int | None = None
    for r in vehicle.telemetry("GLOBAL_POSITION_INT", "HEARTBEAT", "EXTENDED_SYS_STATE"):
        if r.type == "HEARTBEAT":
            armed = bool(int(r.fields.get("base_mode", 0)) & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
        elif r.type == "EXTENDED_SYS_STATE":
            landed_state = int(r.fields.get("landed_state", 0)) or None  # 0: the vehicle does not know
        elif r.boot_ms is not None and (not out or r.boot_ms / 1000.0 > out[-1].t):
            f = r.fields
            air = armed and (landed_state in (2, 3, 4) if landed_state is not None else f["relative_alt"] > 300)
            out.append(Sample(r.boot_ms / 1000.0, f["lat"] * 1e-7, f["lon"] * 1e-7, f["relative_alt"] / 1000.0,
                              air))
    return out


@dataclass
class Flown:
    """A recorded flight in the mission's local ENU frame on the vehicle's clock."""

    t: NDArray[np.float64]
    p: NDArray[np.float64]
    airborne: NDArray[np.bool_]

    @classmethod
    def of(cls, samples: list[Sample], mission: Mission) -> Flown:
        samples = list(samples)  # a recorder may still be appending
        frame = LocalFrame.of(mission.origin)
        depot_z = mission.depot.position[2]
        t = np.array([s.t for s in samples])
        lla = np.array([[s.lat, s.lon, mission.origin.alt] for s in samples])
        p = frame.to_local(lla) if len(samples) else np.zeros((0, 3))
        p[:, 2] = np.array([s.rel for s in samples]) + depot_z
        airborne = np.array([s.airborne for s in samples], dtype=bool)
        return cls(t, p, airborne)

    def flight(self) -> tuple[int, int]:
        """Indices of the first and last airborne samples (take-off and touchdown)."""
        air = np.flatnonzero(self.airborne)
        assert len(air), "the vehicle never took off"
        return int(air[0]), int(air[-1])


def wait_landed(vehicle: SitlVehicle, timeout: float, poll: float = 0.5) -> None:
    """Wall-clock wait until the vehicle took off and is disarmed on the ground again."""
    deadline = time.monotonic() + timeout
    went_up = False
    while time.monotonic() < deadline:
        got = samples_of(vehicle)
        if got:
            s = got[-1]
            went_up |= s.airborne and s.rel > 1.0
            if went_up and not s.airborne:
                return
        time.sleep(poll)
    raise AssertionError(f"the vehicle did not land within {timeout:.0f} s (last {got[-1] if got else None})")


def _path_distance(points: NDArray[np.float64], path: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance of each point to the polyline ``path``."""
    best = np.full(len(points), np.inf)
    a, b = path[:-1], path[1:]
    ab = b - a
    den = np.maximum((ab * ab).sum(axis=1), 1e-12)
    for k in range(0, len(points), 256):
        q = points[k:k + 256]
        s = np.clip(((q[:, None, :] - a[None]) * ab[None]).sum(axis=2) / den[None], 0.0, 1.0)
        c = a[None] + s[..., None] * ab[None]
        best[k:k + 256] = np.linalg.norm(q[:, None, :] - c, axis=2).min(axis=1)
    return best


def judge_mission(mission: Mission, up: UavPlan, flown: Flown) -> dict[str, Any]:
    """Mission mode: tasks, deviation from the trajectory's path, clearances, duration (measured only)."""
    assert up.trajectory is not None
    traj = np.asarray(up.trajectory.position)
    i0, i1 = flown.flight()
    air = flown.p[i0:i1 + 1]
    tasks = {t.id: np.asarray(t.position) for t in mission.tasks}
    task_miss = {tid: float(np.linalg.norm(air - tasks[tid], axis=1).min()) for tid in up.tasks}
    world = World.from_mission(mission)
    clearance = world.clearance(air)
    planned = float(up.trajectory.t[-1] - up.trajectory.t[0])
    flown_s = float(flown.t[i1] - flown.t[i0])
    return {
        "planned_s": round(planned, 2),
        "flown_s": round(flown_s, 2),
        "duration_ratio": round(flown_s / planned, 4),
        "task_miss_m": {k: round(v, 2) for k, v in task_miss.items()},
        "max_deviation_m": round(float(_path_distance(air, traj).max()), 2),
        "min_clearance_m": round(float(clearance.min()), 2),  # to the real obstacles
        "margin_m": mission.safety_margin,
        # horizontal metres from the depot at touchdown (the last airborne sample by the vehicle's land detector)
        "land_miss_m": round(float(np.linalg.norm(flown.p[i1, :2] - np.asarray(mission.depot.position)[:2])), 2),
    }


def judge_trajectory(up: UavPlan, flown: Flown, start: float) -> dict[str, Any]:
    """Trajectory mode: distance from the planned position at every sample (``start`` = the vehicle time
    of trajectory time 0), and the duration take-off to touchdown against the plan's."""
    traj: Trajectory | None = up.trajectory
    assert traj is not None
    arrays = (np.asarray(traj.t), np.asarray(traj.position), np.asarray(traj.velocity))
    i0, i1 = flown.flight()
    err = []
    for k in range(i0, i1 + 1):
        tau = flown.t[k] - start
        want, _ = sample(arrays, tau)
        err.append(float(np.linalg.norm(flown.p[k] - want)))
    planned = float(traj.t[-1] - traj.t[0])
    flown_s = float(flown.t[i1] - flown.t[i0])
    worst = int(np.argmax(err))
    near = range(max(i0, i0 + worst - 60), min(i1, i0 + worst + 60), 5)  # +- 3 s around the worst sample
    around = [(round(float(flown.t[k] - start), 2),
               [round(float(x), 2) for x in flown.p[k] - sample(arrays, flown.t[k] - start)[0]]) for k in near]
    return {
        "planned_s": round(planned, 2),
        "flown_s": round(flown_s, 2),
        "duration_ratio": round(flown_s / planned, 4),
        "max_error_m": round(err[worst], 2),
        "lag_series": _lags(arrays, flown, start, i0, i1, err),
        "max_error_at_s": round(float(flown.t[i0 + worst] - start), 2),
        "error_around_worst": around,  # (trajectory time, flown - planned ENU) every 0.25 s
    }


def _lags(arrays: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]], flown: Flown, start: float,
          i0: int, i1: int, err: list[float], every: float = 2.0) -> list[tuple[float, float, float]]:
    """Every ``every`` seconds: (trajectory time, error m, lag s): how far back on the trajectory (in its own
    time) the flown position is closest to the plan (positive: behind the plan)."""
    out: list[tuple[float, float, float]] = []
    next_t = -1e9
    grid = np.arange(-8.0, 3.0, 0.05)
    for k in range(i0, i1 + 1):
        tau = float(flown.t[k] - start)
        if tau < next_t:
            continue
        next_t = tau + every
        cand = np.array([sample(arrays, tau - g)[0] for g in -grid])
        best = int(np.argmin(np.linalg.norm(cand - flown.p[k], axis=1)))
        out.append((round(tau, 1), round(err[k - i0], 2), round(float(-grid[best]), 2)))
    return out


def sitl_dirs() -> tuple[Path | None, Path | None]:
    """The builds from ARDUPILOT_SITL / PX4_SITL (None where unset)."""
    a, p = os.environ.get("ARDUPILOT_SITL"), os.environ.get("PX4_SITL")
    return (Path(a) if a else None), (Path(p) if p else None)


def city_mission(autopilot: Autopilot) -> Mission:
    """One UAV, three tasks over a 36-obstacle city (``paper-3-5`` seed 1) with short holds, so a flight
    takes about 3 simulated minutes; the UAV flies 8 m/s, 2.5 m/s^2 (the SITL airframes top out near 12 m/s:
    a plan at 12 m/s leaves the vehicle no speed to catch up with in trajectory mode)."""
    m = generate("paper-3-5", 1)
    uav = m.fleet[0].model_copy(update={"autopilot": autopilot, "max_speed": 8.0, "max_accel": 2.5,
                                        "max_climb_rate": 3.0, "max_descent_rate": 2.0, "max_curvature": 0.12,
                                        "endurance": 1800.0})  # all three tasks fit one sortie
    tasks = [t.model_copy(update={"service_time": s}) for t, s in zip(m.tasks, (3.0, 5.0, 2.0), strict=True)]
    return m.model_copy(update={"fleet": [uav], "tasks": tasks, "name": f"sitl-city-{autopilot}"})


def link_of(fleet: SitlFleet, k: int, autopilot: Autopilot, base_port: int) -> VehicleLink:
    """The GCS's link to vehicle ``k`` (the harness's URL: the GCS listens, so it can reconnect)."""
    v = fleet.vehicles[k]
    return VehicleLink(v.url, autopilot=autopilot, system_id=v.system_id)


def start_when_ready(plan: Plan, mission: Mission, links: dict[str, VehicleLink], speedup: float,
                     timeout: float = 60.0, notes: dict[str, list[str]] | None = None) -> None:
    """Start the missions; an arming refusal right after boot (EKF not yet using GPS) is retried."""
    deadline = time.monotonic() + timeout
    while True:
        out = start_fleet_missions(plan, mission, links, time_scale=speedup, notes=notes)
        bad = {u: e for u, e in out.items() if e is not None}
        if not bad:
            return
        assert time.monotonic() < deadline and all("arm" in e for e in bad.values()), bad
        links = {u: links[u] for u in bad}
        time.sleep(1.0)


def fly_mission(fleet: SitlFleet, mission: Mission, autopilot: Autopilot, speedup: float, base_port: int,
                build: BuildOptions | None = None) -> dict[str, Any]:
    """Plan, upload (without the fence: see docs/mavlink.md), start and judge one UAV's mission flight."""
    plan = plan_mission(mission)
    up = plan.uavs[0]
    assert up.trajectory is not None
    links = {up.uav: link_of(fleet, 0, autopilot, base_port)}
    # no fence: a stored PX4 geofence acts (GF_ACTION) when the cornering grazes an exclusion zone, and
    # these flights measure the navigation, not the fence (tests/sitl/test_upload.py covers it)
    # speeds="model": the spans' speeds from the autopilot's own waypoint navigation (see docs/mavlink.md)
    options = UploadOptions(build=build or BuildOptions(speeds="model"), fence=False, rally=False, ceiling=False)
    deadline = time.monotonic() + 60.0
    while True:  # PX4 v1.16.0 answers a MISSION_COUNT MAV_MISSION_ERROR while its navigator is busy (seen
        res = upload_fleet(plan, mission, links, options)[up.uav]  # after boot): a failed upload keeps nothing
        if res.ok or "not accepting mission commands" not in (res.error or "") or time.monotonic() > deadline:
            break
        time.sleep(2.0)
    assert res.ok, (res.state, res.error)
    notes: dict[str, list[str]] = {}
    start_when_ready(plan, mission, links, speedup, notes=notes)
    wait_landed(fleet.vehicles[0], 1.6 * up.trajectory.t[-1] / speedup + 60)
    flown = Flown.of(samples_of(fleet.vehicles[0]), mission)
    out = judge_mission(mission, up, flown)
    out["predicted_s"] = round(sum(leg.predicted for leg in res.legs), 2)
    out["navigation"] = sorted(set(notes.get(up.uav, [])))
    return out


def fly_trajectory(fleet: SitlFleet, mission: Mission, autopilot: Autopilot, speedup: float, base_port: int
                   ) -> dict[str, Any]:
    """Plan and fly one UAV's trajectory in trajectory mode (GUIDED / OFFBOARD setpoints); judge it on the
    vehicle's own telemetry and clock (trajectory time 0 = ``TrajectoryResult.vehicle_start``)."""
    plan = plan_mission(mission)
    up = plan.uavs[0]
    assert up.trajectory is not None
    links = {up.uav: link_of(fleet, 0, autopilot, base_port)}
    # at 5x a 0.2 s wall-clock stall of this shared machine is 1 s of vehicle time: the watchdog waits
    # 3 vehicle seconds (ArduCopter's own GUID_TIMEOUT); the GCS sets PX4's offboard-loss timeout above it
    # (fly.offboard_loss_time) and the test checks the vehicle said so
    # PX4's SIH airframe has a linear air drag its velocity integrator would otherwise carry: fed forward
    drag = sih_drag(links[up.uav]) if autopilot == "px4" else 0.0
    options = TrajectoryOptions(time_scale=speedup, lead_in=3.0, link_timeout=8.0, stream_timeout=3.0,
                                start_timeout=60.0, drag=drag)
    deadline = time.monotonic() + 90.0
    while True:  # arming is refused until the EKF uses GPS, some seconds after the harness saw a fix
        res = fly_trajectories(plan, mission, links, options)[up.uav]
        if res.completed or "arm" not in (res.error or "") or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    assert res.completed and res.vehicle_start is not None, (res.error, res.watchdog, res.notes)
    time.sleep(2.0)  # the last telemetry of the landing
    flown = Flown.of(samples_of(fleet.vehicles[0]), mission)
    out = judge_trajectory(up, flown, res.vehicle_start)
    last = samples_of(fleet.vehicles[0])[-1]
    out["landed"] = res.landed
    out["on_ground"] = not last.airborne
    out["notes"] = res.notes
    out["offboard_loss_s"] = offboard_loss_time(options) if autopilot == "px4" else None
    out["drag"] = drag
    return out


def sih_drag(link: VehicleLink) -> float:
    """PX4 SIH's linear air drag per unit of mass (SIH_KDV / SIH_MASS, 1/s), read from the vehicle itself."""
    client = connect(link, 30.0)
    try:
        kdv, _ = client.read_param("SIH_KDV")
        mass, _ = client.read_param("SIH_MASS")
    finally:
        client.transport.close()
    return round(kdv / mass, 4)


def fleet_mission() -> Mission:
    """Four UAVs (2 PX4, 2 ArduCopter: the scenario's alternating classes) and eight tasks over a
    42-obstacle city (``paper-8-4`` seed 1), 8 m/s, 2 s services, the makespan weighted so all four fly;
    stage 3 staggers their departures (0-15 s) to keep 15 m between them."""
    m = generate("paper-8-4", 1)
    fleet = [u.model_copy(update={"max_speed": 8.0, "max_accel": 2.5, "max_climb_rate": 3.0,
                                  "max_descent_rate": 2.0, "max_curvature": 0.12}) for u in m.fleet]
    tasks = [t.model_copy(update={"service_time": 2.0}) for t in m.tasks]
    return m.model_copy(update={"fleet": fleet, "tasks": tasks, "name": "sitl-city-fleet",
                                "objective": m.objective.model_copy(update={"beta": 20.0})})


def closest_approach(tracks: dict[str, Flown], starts: dict[str, float], grid: float = 0.25
                     ) -> tuple[float, float, str]:
    """The closest approach of two airborne vehicles at the same trajectory time (each vehicle's own clock
    minus its trajectory time 0): (metres, when, between whom)."""
    span = [(f.t - starts[u]) for u, f in tracks.items()]
    end = max(float(s[-1]) for s in span)
    times = np.arange(0.0, end, grid)
    pos: dict[str, NDArray[np.float64]] = {}
    for (uav, f), tau in zip(tracks.items(), span, strict=True):
        p = np.stack([np.interp(times, tau, f.p[:, k], left=np.nan, right=np.nan) for k in range(3)], axis=1)
        air = np.interp(times, tau, f.airborne.astype(float), left=0.0, right=0.0) > 0.5
        p[~air] = np.nan
        pos[uav] = p
    best = (float("inf"), 0.0, "")
    names = list(pos)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = np.linalg.norm(pos[a] - pos[b], axis=1)
            if np.all(np.isnan(d)):
                continue
            k = int(np.nanargmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), float(times[k]), f"{a} / {b}")
    return best
