"""A planned mission flown by the mock fleet: in mission mode (uploaded items) and in trajectory mode."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from gcs.mavlink.fly import TrajectoryOptions, fly_trajectories, sample, start_fleet_missions
from gcs.mavlink.upload import UploadState, upload_fleet
from planner.model import Mission, Plan
from planner.world.world import World
from sitl_mocks.fleet import MockFleet
from sitl_mocks.vehicle import FlightParams, TelemetrySample
from tests.support.links import memory_vehicle, vehicle_links
from tests.support.plans import home_of, straight_plan
from tests.support.tracking import short_plan, tracking_errors


@pytest.fixture(scope="module")
def demo() -> tuple[Mission, Plan]:
    """``gcs scenario --preset demo`` planned by the real pipeline (three stages)."""
    from planner.pipeline import plan_mission
    from planner.scenarios import generate

    mission = generate("demo", 1)
    return mission, plan_mission(mission, mission.planner)


def _flown(log: list[TelemetrySample], depot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([s.t for s in log])
    p = np.array([s.position for s in log]) + depot  # the mock flies in ENU at home = the depot
    return t, p


def _check_visits(mission: Mission, plan_tasks: list[str], t: np.ndarray, p: np.ndarray, radius: float,
                  ardupilot: bool) -> None:
    tasks = {task.id: task for task in mission.tasks}
    for tid in plan_tasks:
        d = np.linalg.norm(p - np.asarray(tasks[tid].position), axis=1)
        inside = d <= radius
        assert inside.any(), f"task {tid} never visited (closest {d.min():.1f} m)"
        # the longest stay inside the acceptance radius covers the service time
        longest, start = 0.0, None
        for k, flag in enumerate(inside):
            if flag and start is None:
                start = t[k]
            if (not flag or k == len(inside) - 1) and start is not None:
                longest = max(longest, t[k] - start)
                start = None
        need = math.ceil(tasks[tid].service_time) if ardupilot else tasks[tid].service_time
        assert longest >= need - 0.05, f"task {tid}: held {longest:.2f} s of {need} s"


PX4_LIKE_THE_SITL = pytest.mark.xfail(
    strict=False, reason="the mock now flies PX4 v1.16 SIH's own navigation (0.90 of the cruise, turn speeds at a "
    "2 m acceptance radius): the GCS's default mean-speed timing is ~15 % short for it (the real SITL: +9 %, "
    "docs/benchmarks.md), and its OFFBOARD position loop lags 2-3 m at 8 m/s (the real one more)")


@pytest.mark.parametrize("autopilot", [pytest.param("px4", marks=PX4_LIKE_THE_SITL),
                                       pytest.param("ardupilot", marks=pytest.mark.slow)])
def test_demo_plan_flown_in_mission_mode(demo: tuple[Mission, Plan], autopilot: str) -> None:
    mission, plan = demo
    flying = [u for u in plan.uavs if u.trajectory is not None and u.tasks]
    assert flying
    speedup = 40.0
    depot = np.asarray(mission.depot.position)
    world = World.from_mission(mission)
    with MockFleet(len(flying), autopilot, speedup=speedup, home=home_of(mission)) as fleet:  # type: ignore[arg-type]
        links = vehicle_links(fleet, [u.uav for u in flying])
        results = upload_fleet(plan, mission, links)
        assert all(r.state is UploadState.VERIFIED for r in results.values()), results
        started = start_fleet_missions(plan, mission, links, time_scale=speedup)
        assert all(v is None for v in started.values()), started
        longest = max(u.trajectory.t[-1] for u in flying if u.trajectory is not None)
        deadline = longest * 1.5 / speedup
        import time

        t_end = time.monotonic() + deadline
        while time.monotonic() < t_end and not all(v.mission_finished and not v.armed for v in fleet.vehicles):
            time.sleep(0.1)
        for i, up in enumerate(flying):
            assert up.trajectory is not None
            log = fleet.telemetry(i)
            t, p = _flown(log, depot)
            airborne = np.flatnonzero(p[:, 2] - depot[2] > 0.05)
            assert len(airborne), f"{up.uav} never took off"
            flown = t[airborne[-1]] - t[airborne[0]]
            planned = up.trajectory.t[-1] - up.trajectory.t[0]
            assert abs(flown - planned) <= 0.10 * planned, f"{up.uav}: flew {flown:.1f} s, planned {planned:.1f} s"
            _check_visits(mission, up.tasks, t, p, 2.0, autopilot == "ardupilot")
            clearance = world.clearance(p[airborne])
            assert clearance.min() >= mission.safety_margin - 0.05, f"{up.uav}: {clearance.min():.2f} m"


def _trajectory_errors(fleet: MockFleet, index: int, plan: Plan, depot: np.ndarray, start: float | None,
                       taus: list[float] | None = None) -> np.ndarray:
    up = plan.uavs[index]
    assert up.trajectory is not None
    return tracking_errors(fleet.vehicles[index], up.trajectory, start, depot, taus)


# 3x: the mock places each setpoint on the GCS's clock (its time stamp), so thread stalls of a loaded
# machine no longer become tracking error (docs/mavlink.md, "Trajectory mode", for the figures)
@pytest.mark.parametrize("autopilot", [pytest.param("px4", marks=PX4_LIKE_THE_SITL), "ardupilot"])
def test_trajectory_mode_tracks_within_two_metres(mission: Mission, autopilot: str) -> None:
    short, plan = short_plan(mission)
    speedup = 3.0
    depot = np.asarray(mission.depot.position)
    with MockFleet(2, autopilot, speedup=speedup, home=home_of(mission)) as fleet:  # type: ignore[arg-type]
        results = fly_trajectories(plan, short, vehicle_links(fleet, ["uav1", "uav2"]),
                                   TrajectoryOptions(time_scale=speedup))
        assert all(r.completed and r.landed for r in results.values()), results
        for i, up in enumerate(plan.uavs):
            # the landing setpoint was held until touchdown, then the GCS disarmed: down on the pad
            final = fleet.telemetry(i)[-1]
            assert not fleet.vehicles[i].armed and final.position[2] == 0.0, (results[up.uav], final)
            assert float(np.linalg.norm(final.position[:2])) < 0.3, final.position
            errors = _trajectory_errors(fleet, i, plan, depot, results[up.uav].start)
            assert up.trajectory is not None
            duration = up.trajectory.t[-1] - up.trajectory.t[0]
            assert len(errors) > 0.9 * duration / 0.02, (len(errors), duration)  # every physics step compared
            assert errors.max() <= 2.0, f"{up.uav}: off by {errors.max():.2f} m"
            t, p = _flown(fleet.telemetry(i), depot)
            _check_visits(short, up.tasks, t, p, 2.0, False)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_demo_plan_flown_in_trajectory_mode(demo: tuple[Mission, Plan], autopilot: str) -> None:
    mission, plan = demo
    flying = Plan.model_validate({**plan.model_dump(by_alias=True), "uavs": [
        u.model_dump(by_alias=True) for u in plan.uavs if u.trajectory is not None and u.tasks]})
    speedup = 1.0  # real time: the shared 2-core test machine stalls threads; at a speed-up a stall costs more
    # a stall can also outlast PX4's 1 s offboard-loss time; the watchdog is tested on its own above
    flight = FlightParams(offboard_timeout=3.0)
    options = TrajectoryOptions(time_scale=speedup, stream_timeout=3.0, link_timeout=6.0)
    depot = np.asarray(mission.depot.position)
    world = World.from_mission(mission)
    with MockFleet(len(flying.uavs), autopilot, speedup=speedup, home=home_of(mission),  # type: ignore[arg-type]
                   flight=flight) as fleet:
        results = fly_trajectories(flying, mission, vehicle_links(fleet, [u.uav for u in flying.uavs]), options)
        assert all(r.completed for r in results.values()), results
        for i, up in enumerate(flying.uavs):
            taus: list[float] = []
            errors = _trajectory_errors(fleet, i, flying, depot, results[up.uav].start, taus)
            worst = int(np.argmax(errors))
            print(f"{autopilot} {up.uav}: max tracking error {errors.max():.2f} m at t = {taus[worst]:.1f} s "
                  f"over {len(errors)} steps; 99th percentile {np.percentile(errors, 99):.2f} m")
            assert errors.max() <= 2.0, f"{up.uav}: off by {errors.max():.2f} m"
            t, p = _flown(fleet.telemetry(i), depot)
            _check_visits(mission, up.tasks, t, p, 2.0, False)
            air = p[p[:, 2] - depot[2] > 0.05]
            assert world.clearance(air).min() >= mission.safety_margin - 2.0


def test_watchdog_stops_a_vehicle_whose_link_stalls(mission: Mission) -> None:
    dx, dy, _ = mission.depot.position
    short = Mission.model_validate({**mission.model_dump(by_alias=True), "obstacles": [], "tasks": [
        {"id": "far", "position": [dx + 200, dy, 25.0], "service_time": 1.0}]})
    plan = straight_plan(short, {"uav1": ["far"]}, cruise_altitude=12.0)
    speedup = 3.0
    with MockFleet(1, "px4", speedup=speedup, home=home_of(mission)) as fleet:
        vehicle = fleet.vehicles[0]

        def cut() -> None:
            import time

            while not vehicle.armed:
                time.sleep(0.05)
            time.sleep(8.0 / speedup)
            vehicle.port.silent_until = time.monotonic() + 30.0  # the radio link goes quiet

        threading.Thread(target=cut, daemon=True).start()
        results = fly_trajectories(plan, short, vehicle_links(fleet, ["uav1"]), TrajectoryOptions(time_scale=speedup))
        r = results["uav1"]
        assert not r.completed and r.watchdog, r
        assert "stalled" in r.watchdog[0] or "left offboard" in r.watchdog[0]
        import time

        time.sleep(2.0 / speedup)
        assert vehicle.mode == "hold"  # its own offboard-loss failsafe (the GCS's command cannot get through)
        assert abs(vehicle.velocity).max() < 0.5


def test_mock_places_setpoints_on_the_senders_clock() -> None:
    """Setpoints handled late (a stalled vehicle thread) still act at the moment their stamps say."""
    _, vehicle = memory_vehicle("px4", 1)  # not started: its clock is set by hand
    speed = np.array([4.0, 0.0, 0.0])

    def feed(stamp: float, received: float) -> None:
        vehicle.sim_time = received
        vehicle._note_setpoint(speed * stamp, speed, np.zeros(3), round(stamp * 1000))

    feed(1.0, 11.0)  # the least-delayed one: the sender's clock is 10 s behind this one
    for k in range(1, 21):
        feed(1.0 + 0.05 * k, 13.0)  # the rest all handled at once, 1-2 s late
    assert vehicle.setpoint_offset == pytest.approx(10.0)
    for t in (11.02, 11.37, 11.99):
        pos, vel, _ = vehicle._setpoint_at(t)
        assert pos == pytest.approx(speed * (t - 10.0)) and vel == pytest.approx(speed)
    pos, _, _ = vehicle._setpoint_at(12.5)  # past the newest: predicted from it
    assert pos == pytest.approx(speed * 2.5)


def test_sample_holds_still_outside_the_trajectory(plan: Plan) -> None:
    up = plan.uavs[0]
    assert up.trajectory is not None
    t0, t1 = up.trajectory.t[0], up.trajectory.t[-1]
    for tau, k in ((t0 - 1.0, 0), (t1 + 5.0, -1)):
        pos, vel = sample(up.trajectory, tau)
        assert pos == pytest.approx(np.asarray(up.trajectory.position[k])) and not vel.any()
