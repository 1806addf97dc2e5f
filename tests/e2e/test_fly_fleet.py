"""Through the service to the air: post a mission, plan it, upload it to a mixed PX4 / ArduPilot mock
fleet over partly lossy links, fly every vehicle (sped up, simulated time), and judge the result
from the flown telemetry alone.

The demo preset runs by default; ``paper-240-24`` with 24 vehicles is the slow test of issue 8.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.typing import NDArray
from scipy.spatial.distance import pdist

from gcs.api.app import create_app
from gcs.mavlink.fly import TrajectoryOptions, fly_trajectories, start_fleet_missions
from gcs.mavlink.upload import VehicleLink
from gcs.settings import ServiceSettings
from planner.model import Mission, Plan
from planner.scenarios import generate
from planner.world.world import World
from sitl_mocks.faults import Faults
from sitl_mocks.process_fleet import FlownLog, ProcessMockFleet, VehicleSpec
from sitl_mocks.vehicle import FlightParams
from tests.support.links import vehicle_links
from tests.support.plans import home_of

HOLD_RADIUS = 3.0  # m: a vehicle holding at a task stays this close (acceptance radius 2 m + tracking)
GRID = 0.5  # s: common time grid for the separation check
CLEARANCE_TOL = 0.05  # m of numerical slack on the inflated obstacles
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"  # what each flight measured, as JSON


@dataclass
class Flown:
    """One vehicle's flown log on the mission clock.

    Each mock keeps its own simulated clock; a log is put on the mission clock by aligning the moment
    the vehicle entered its mission with the planned departure, which the GCS commands on one wall clock.
    """

    t: NDArray[np.float64]
    p: NDArray[np.float64]
    airborne: NDArray[np.bool_]


def _plan_via_service(client: TestClient, mission: Mission, timeout: float) -> tuple[str, Plan]:
    r = client.post("/v1/missions", json=mission.model_dump(mode="json", by_alias=True))
    assert r.status_code == 202, r.text
    mid = r.json()["id"]
    deadline = time.monotonic() + timeout
    while (status := client.get(f"/v1/missions/{mid}").json())["status"] not in ("done", "failed", "cancelled"):
        assert time.monotonic() < deadline, status
        time.sleep(0.5)
    assert status["status"] == "done", status
    return mid, Plan.model_validate(client.get(f"/v1/missions/{mid}/plan").json())


def _upload_via_service(client: TestClient, mid: str, links: dict[str, VehicleLink], timeout: float) -> None:
    body = {
        "vehicles": {
            uav: {"url": link.url, "system_id": link.system_id, "autopilot": link.autopilot}
            for uav, link in links.items()
        }
    }
    up = client.post(f"/v1/missions/{mid}/uploads", json=body)
    assert up.status_code == 202, up.text
    deadline = time.monotonic() + timeout
    while (st := client.get(up.json()["status_url"]).json())["status"] not in ("done", "failed"):
        assert time.monotonic() < deadline, st
        time.sleep(0.3)
    assert st["status"] == "done", {u: (v["state"], v.get("error")) for u, v in st["vehicles"].items()}


def _fleet(mission: Mission, speedup: float, lossy_every: int) -> ProcessMockFleet:
    """One mock vehicle per UAV, flying with that UAV's limits; every ``lossy_every``-th link drops 10 %.

    The vehicles run in their own processes (four at most): in the GCS's process their physics loops
    would starve its setpoint streams.
    """
    home = home_of(mission)  # vehicles stand at the depot before take-off
    specs = [
        VehicleSpec(
            k + 1, u.autopilot, home, speedup,
            Faults(loss=0.10, seed=k) if k % lossy_every == lossy_every - 1 else Faults(seed=k),
            FlightParams(max_speed=u.max_speed, max_accel=u.max_accel,
                         climb_rate=min(u.max_climb_rate, u.max_descent_rate)),
        )
        for k, u in enumerate(mission.fleet)
    ]
    return ProcessMockFleet(specs, processes=min(4, len(specs)))


def _flown(log: FlownLog, mode: str, departure: float, depot: NDArray[np.float64]) -> Flown:
    t = np.array([s.t for s in log.telemetry])
    p = np.array([s.position for s in log.telemetry]) + depot  # the mock logs ENU at its home, the depot
    armed = np.array([s.armed for s in log.telemetry])
    if mode == "trajectory":
        # every setpoint carries the GCS's trajectory time: the least-delayed one fixes the offset
        stamps = np.array(log.setpoints)
        assert len(stamps), "the vehicle received no setpoints"
        live = stamps[stamps[:, 1] > 0]
        offset = float(np.min(live[:, 0] - live[:, 1]))
    else:
        started = np.array([s.armed and s.mode == "mission" for s in log.telemetry])
        assert started.any(), "the vehicle never started its mission"
        offset = float(t[np.argmax(started)]) - departure
    airborne = armed & (p[:, 2] > 0.5)
    return Flown(t - offset, p, airborne)


def fly_and_check(
    mission: Mission, tmp: Path, mode: str, speedup: float, plan_timeout: float, lossy_every: int
) -> None:
    """Plan through the service, upload, fly in ``mode`` ("mission" or "trajectory"), and judge."""
    settings = ServiceSettings(database_url=f"sqlite:///{tmp / 'gcs.sqlite3'}", path_db_dir=tmp / "paths")
    index = {u.id: k for k, u in enumerate(mission.fleet)}
    with _fleet(mission, speedup, lossy_every) as fleet:
        with TestClient(create_app(settings)) as client:
            mid, plan = _plan_via_service(client, mission, plan_timeout)
            flying = [u for u in plan.uavs if u.tasks and u.trajectory is not None]
            every = vehicle_links(fleet, [u.id for u in mission.fleet])
            links = {u.uav: every[u.uav] for u in flying}
            _upload_via_service(client, mid, links, timeout=300)
        planned_end = max(u.trajectory.t[-1] for u in flying if u.trajectory is not None)
        if mode == "trajectory":
            # a sped-up simulator stretches wall-clock stalls of this shared machine: a longer lead-in and
            # watchdog than the real-time defaults keep a stall from reading as a dead link
            options = TrajectoryOptions(rate_hz=20, time_scale=speedup, lead_in=3.0, link_timeout=8.0)
            results = fly_trajectories(plan, mission, links, options)
            failed = {u: (r.error, r.watchdog) for u, r in results.items() if not r.completed or r.error}
            assert not failed, failed
        else:
            started = start_fleet_missions(plan, mission, links, time_scale=speedup)
            assert all(v is None for v in started.values()), started
        deadline = time.monotonic() + 1.3 * planned_end / speedup + 30
        went_up: set[str] = set()
        while time.monotonic() < deadline:
            states = fleet.states()
            now = {u.uav: states[index[u.uav]] for u in flying}
            went_up |= {uav for uav, s in now.items() if s.armed and s.position[2] > 0.5}
            if len(went_up) == len(flying) and all(not s.armed or s.position[2] <= 0.5 for s in now.values()):
                break
            time.sleep(1.0)
        logs = fleet.logs()
    depot = np.asarray(mission.depot.position)
    flown = {
        u.uav: _flown(logs[index[u.uav]], mode, u.trajectory.t[0], depot) for u in flying if u.trajectory is not None
    }
    summary = _judge(mission, plan, flown, planned_end, check_separation=mode == "trajectory")
    ARTIFACTS.mkdir(exist_ok=True)
    name = re.sub(r"[^\w.-]", "_", mission.name)
    (ARTIFACTS / f"flight_{name}_{mode}.json").write_text(json.dumps(summary, indent=2))


def _judge(mission: Mission, plan: Plan, flown: dict[str, Flown], planned_end: float, check_separation: bool
           ) -> dict[str, Any]:
    """Every check of issue 8 on the flown logs (separation only where the GCS keeps the plan's clock);
    returns what was measured, for the test's artifact."""
    world = World.from_mission(mission)
    depot = np.asarray(mission.depot.position)
    budget = {u.id: u.endurance for u in mission.fleet}
    tasks = {t.id: t for t in mission.tasks}
    landed_at: dict[str, float] = {}
    min_clearance: dict[str, float] = {}
    for u in plan.uavs:
        if u.uav not in flown:
            continue
        f = flown[u.uav]
        air = np.flatnonzero(f.airborne)
        assert len(air), f"{u.uav} never took off"
        assert not f.airborne[-1], f"{u.uav} is still flying at the end, at {f.p[-1].round(2).tolist()}"
        # PX4 stops and holds over the pad before NAV_LAND now (builder._final_approach; v1.16 SITL: 0.74 m at
        # touchdown, was 2.7 m short); docs/mavlink.md "PX4 lands short of a shallow approach"
        assert np.linalg.norm(f.p[-1] - depot) < 3.0, f"{u.uav} did not land at the depot: {f.p[-1]}"
        duration = f.t[air[-1]] - f.t[air[0]]
        assert duration <= budget[u.uav], f"{u.uav} flew {duration:.0f} s, endurance {budget[u.uav]:.0f} s"
        landed_at[u.uav] = f.t[air[-1]]
        for tid in u.tasks:
            task = tasks[tid]
            near = np.linalg.norm(f.p - np.asarray(task.position), axis=1) <= HOLD_RADIUS
            assert near.any(), f"{u.uav} never reached {tid}"
            held = _longest_run(f.t, near)
            assert held >= task.service_time - 0.5, f"{u.uav} held {tid} {held:.1f} s of {task.service_time} s"
        clearance = world.clearance(f.p[air])
        worst = int(np.argmin(clearance))
        min_clearance[u.uav] = float(clearance[worst])
        assert clearance[worst] >= mission.safety_margin - CLEARANCE_TOL, (
            f"{u.uav} flew {clearance[worst]:.2f} m from an obstacle at {f.p[air][worst]}"
        )
    makespan = max(landed_at.values())
    per_uav = {
        u.uav: (round(landed_at[u.uav]), round(u.trajectory.t[-1]))
        for u in plan.uavs
        if u.uav in landed_at and u.trajectory is not None
    }
    assert abs(makespan - planned_end) <= 0.10 * planned_end, (
        f"flown makespan {makespan:.0f} s, planned {planned_end:.0f} s; landed / planned per UAV: {per_uav}"
    )
    summary: dict[str, Any] = {
        "flying_uavs": len(landed_at), "planned_makespan_s": round(planned_end, 1),
        "flown_makespan_s": round(makespan, 1), "landed_vs_planned_s": per_uav,
        "min_clearance_m": round(min(min_clearance.values()), 2),
    }
    if check_separation:  # mission mode leaves the timing to each autopilot: UAVs drift apart by seconds
        closest = _closest_approach(flown)
        summary["closest_approach_m"] = round(closest[0], 2)
        assert closest[0] >= mission.planner.smoothing.min_separation - 0.5, (
            f"closest approach {closest[0]:.1f} m at t = {closest[1]:.1f} s ({closest[2]})"
        )
    return summary


def _longest_run(t: NDArray[np.float64], mask: NDArray[np.bool_]) -> float:
    best, start = 0.0, None
    for k, m in enumerate(mask):
        if m and start is None:
            start = k
        if (not m or k == len(mask) - 1) and start is not None:
            end = k if m else k - 1
            best = max(best, float(t[end] - t[start]))
            start = None
    return best


def _closest_approach(flown: dict[str, Flown]) -> tuple[float, float, str]:
    """The closest approach of any two airborne UAVs on a common grid: (metres, when, who and where)."""
    end = max(f.t[-1] for f in flown.values())
    grid = np.arange(0.0, end, GRID)
    pos = np.full((len(grid), len(flown), 3), np.nan)
    for j, f in enumerate(flown.values()):
        inside = (grid >= f.t[0]) & (grid <= f.t[-1])
        air = np.interp(grid[inside], f.t, f.airborne.astype(float)) > 0.5
        for axis in range(3):
            col = np.interp(grid[inside], f.t, f.p[:, axis])
            pos[np.flatnonzero(inside)[air], j, axis] = col[air]
    closest, when, where = np.inf, 0.0, ""
    names = list(flown)
    for k in range(len(grid)):
        up = np.flatnonzero(~np.isnan(pos[k, :, 0]))
        if len(up) >= 2:
            d = pdist(pos[k, up])
            if d.min() < closest:
                closest, when = float(d.min()), float(grid[k])
                where = ", ".join(f"{names[j]} at {np.round(pos[k, j], 1).tolist()}" for j in up)
    return closest, when, where


@pytest.mark.slow
def test_demo_fleet_flies_the_plan_in_trajectory_mode(tmp_path: Path) -> None:
    fly_and_check(generate("demo", 1), tmp_path, "trajectory", speedup=4.0, plan_timeout=300, lossy_every=2)


@pytest.mark.xfail(reason="the calibrated mock (issue 13) flies the demo mission 1.33x the plan's makespan at 40x "
                          "(229-232 s for 172 s, default and 'model' speeds alike), while the real SITLs fly their "
                          "missions within 6 % (tests/sitl/test_flight_mission.py): a mock calibration gap at high "
                          "speed-ups, recorded, not hidden. Not re-measured after ArduCopter's S-curve chain: on "
                          "2026-12-17 13:15-13:51 UTC (load 8-13) 3 runs failed before the flight, twice on the "
                          "10 %-loss link's 'no PARAM_VALUE for WPNAV_* after PARAM_REQUEST_READ (1 retries)' "
                          "(the GCS's parameter confirmation), once 'no answer to item N after 5 retries' on all "
                          "three uploads", strict=False)
def test_demo_fleet_flies_the_plan_in_mission_mode(tmp_path: Path) -> None:
    fly_and_check(generate("demo", 1), tmp_path, "mission", speedup=40.0, plan_timeout=300, lossy_every=2)


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_paper_240_24_through_the_service_to_the_air(tmp_path: Path) -> None:
    mission = generate("paper-240-24", 1)
    assert len(mission.fleet) == 24 and {u.autopilot for u in mission.fleet} == {"px4", "ardupilot"}
    # 2x, not 4x: 16 setpoint streams and 24 vehicles share two cores with the service, and a sped-up
    # clock turns every scheduling stall of the GCS into a longer one in simulated time
    fly_and_check(mission, tmp_path, "trajectory", speedup=2.0, plan_timeout=1200, lossy_every=4)
