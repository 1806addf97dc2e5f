"""Trajectory-mode tracking error of the mock fleet: the measure the tests use, and a command that repeats it.

``python -m tests.support.tracking --autopilot px4 --speedup 4 --runs 5`` flies the two-UAV short plan of
``tests/sitl_mocks/test_flight.py`` (the example mission's depot, two nearby tasks, straight legs at
8 m) in trajectory mode and prints, per run, each UAV's worst distance from the planned position over
every physics step, and where it came down. The truth is the wall clock, not the messages: the mock's
simulated time maps to wall time and the GCS's trajectory time 0 is a wall instant.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.fly import TrajectoryOptions, fly_trajectories, sample
from planner.model import Mission, Plan, Trajectory
from sitl_mocks.fleet import MockFleet
from sitl_mocks.vehicle import MockVehicle, Personality
from tests.support.links import vehicle_links
from tests.support.plans import example_mission, home_of, straight_plan


def tracking_errors(vehicle: MockVehicle, trajectory: Trajectory, start: float | None,
                    depot: NDArray[np.float64], taus: list[float] | None = None) -> NDArray[np.float64]:
    """Flown minus planned position (m) at every physics step inside the trajectory's time span.

    ``start`` is the GCS's wall instant (time.monotonic()) of trajectory time 0 (``TrajectoryResult.start``);
    the vehicle logs ENU at its home, the depot.
    """
    assert start is not None, "the flight never started"
    offset = (start - vehicle.wall_start) * vehicle.speedup  # simulated time at trajectory time 0
    with vehicle._lock:
        log = list(vehicle.log)
    arrays = (np.asarray(trajectory.t), np.asarray(trajectory.position), np.asarray(trajectory.velocity))
    errors = []
    for s in log:
        tau = s.t - offset
        if trajectory.t[0] <= tau <= trajectory.t[-1]:
            want, _ = sample(arrays, tau)
            errors.append(float(np.linalg.norm(np.asarray(s.position) + depot - want)))
            if taus is not None:
                taus.append(tau)
    return np.asarray(errors)


def short_plan(mission: Mission) -> tuple[Mission, Plan]:
    """Two UAVs, one nearby task each, no obstacles: the default-run trajectory-mode flight."""
    dx, dy, _ = mission.depot.position
    short = Mission.model_validate({**mission.model_dump(by_alias=True), "obstacles": [], "tasks": [
        {"id": "near-east", "position": [dx + 45, dy + 10, 18.0], "service_time": 2.0},
        {"id": "near-north", "position": [dx - 15, dy + 40, 12.0], "service_time": 1.0}]})
    return short, straight_plan(short, {"uav1": ["near-east"], "uav2": ["near-north"]}, cruise_altitude=8.0)


def fly_once(mission: Mission, autopilot: Personality, speedup: float) -> list[tuple[str, float, float, bool]]:
    """One flight of the short plan: per UAV (id, worst error m, distance from the pad at the end m, landed)."""
    short, plan = short_plan(mission)
    depot = np.asarray(mission.depot.position)
    with MockFleet(len(plan.uavs), autopilot, speedup=speedup, home=home_of(mission)) as fleet:
        results = fly_trajectories(plan, short, vehicle_links(fleet, [u.uav for u in plan.uavs]),
                                   TrajectoryOptions(time_scale=speedup))
        out = []
        for i, up in enumerate(plan.uavs):
            r = results[up.uav]
            assert up.trajectory is not None
            errors = tracking_errors(fleet.vehicles[i], up.trajectory, r.start, depot) if r.completed else None
            final = np.asarray(fleet.telemetry(i)[-1].position)
            worst = float(errors.max()) if errors is not None and len(errors) else float("inf")  # not flown
            out.append((up.uav, worst, float(np.linalg.norm(final[:2])), r.landed))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args(argv)
    mission = example_mission()
    worst = 0.0
    for k in range(args.runs):
        t0 = time.monotonic()
        flown = fly_once(mission, args.autopilot, args.speedup)
        worst = max([worst, *(e for _, e, _, _ in flown)])
        cells = ", ".join(f"{u} {e:.2f} m (pad {d:.2f} m{'' if landed else ', NOT LANDED'})"
                          for u, e, d, landed in flown)
        print(f"{args.autopilot} x{args.speedup:g} run {k + 1}: {cells}  [{time.monotonic() - t0:.1f} s]", flush=True)
    print(f"{args.autopilot} x{args.speedup:g}: worst tracking error over {args.runs} runs {worst:.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
