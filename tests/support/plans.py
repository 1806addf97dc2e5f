"""The suite's fixture plans: straight legs with a trapezoidal speed profile, sampled at 0.1 s.

A stand-in for stage 3's time-scaled splines with the same shape of data (legs, a trajectory with
the holds at the tasks in it), so the MAVLink side can be exercised without running the planner;
``quick_plan`` / ``quick_upload`` stand in for the pipeline and the upload in the service's tests
(re-exported by ``tests/gcs/api/standin.py``), and ``home_of`` gives the vehicles' home at the depot.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.geodesy import LocalFrame
from planner.model import UAV, Leg, Mission, ObjectiveValue, Plan, Trajectory, UavPlan


def home_of(mission: Mission) -> tuple[float, float, float]:
    """The depot as the vehicles' geodetic home (lat, lon, alt AMSL)."""
    g = LocalFrame.of(mission.origin).to_geodetic(np.asarray(mission.depot.position))
    return float(g[0]), float(g[1]), mission.origin.alt + mission.depot.position[2]


def _leg_profile(a: NDArray[np.float64], b: NDArray[np.float64], uav: UAV
                 ) -> tuple[float, float, float]:
    """(cruise speed, accel, duration) of a straight rest-to-rest leg within the UAV's limits."""
    d = b - a
    length = float(np.linalg.norm(d))
    if length < 1e-9:
        return 0.0, uav.max_accel, 0.0
    dz = abs(float(d[2]))
    rate = uav.max_climb_rate if d[2] > 0 else uav.max_descent_rate
    v = uav.max_speed if dz < 1e-9 else min(uav.max_speed, rate * length / dz)
    acc = uav.max_accel
    if v * v / acc > length:  # never reaches cruise: triangular profile
        v = math.sqrt(acc * length)
    duration = length / v + v / acc
    return v, acc, duration


def _sample_leg(a: NDArray[np.float64], b: NDArray[np.float64], v: float, acc: float, duration: float,
                times: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    length = float(np.linalg.norm(b - a))
    u = (b - a) / length
    ta = v / acc
    s = np.where(times < ta, 0.5 * acc * times**2,
                 np.where(times > duration - ta, length - 0.5 * acc * (duration - times) ** 2,
                          0.5 * acc * ta**2 + v * (times - ta)))
    sd = np.where(times < ta, acc * times, np.where(times > duration - ta, acc * (duration - times), v))
    return a + s[:, None] * u, sd[:, None] * u


def straight_plan(mission: Mission, routes: Mapping[str, Sequence[str]], dt: float = 0.1,
                  cruise_altitude: float | None = None) -> Plan:
    """A plan flying each UAV depot -> its tasks -> depot in straight legs (holds included).

    With ``cruise_altitude`` the UAV first climbs vertically over the depot to that height and
    descends vertically at the end (like a real take-off), otherwise legs start on the ground.
    """
    tasks = {t.id: t for t in mission.tasks}
    fleet = {u.id: u for u in mission.fleet}
    depot = np.asarray(mission.depot.position, dtype=np.float64)
    uav_plans: list[UavPlan] = []
    for uav_id, order in routes.items():
        uav = fleet[uav_id]
        nodes: list[tuple[str, NDArray[np.float64], float]] = [("depot", depot, 0.0)]
        if cruise_altitude is not None:
            nodes.append(("depot", depot + np.array([0.0, 0.0, cruise_altitude]), 0.0))
        nodes += [(tid, np.asarray(tasks[tid].position, dtype=np.float64), tasks[tid].service_time)
                  for tid in order]
        if cruise_altitude is not None:
            nodes.append(("depot", depot + np.array([0.0, 0.0, cruise_altitude]), 0.0))
        nodes.append(("depot", depot, 0.0))
        ts: list[float] = [0.0]
        ps: list[NDArray[np.float64]] = [depot.copy()]
        vs: list[NDArray[np.float64]] = [np.zeros(3)]
        legs: list[Leg] = []
        clock = 0.0
        for (fa, a, _), (fb, b, hold) in itertools.pairwise(nodes):
            v, acc, duration = _leg_profile(a, b, uav)
            if duration > 0:
                local = np.arange(dt, duration, dt)
                local = np.append(local, duration)
                pos, vel = _sample_leg(a, b, v, acc, duration, local)
                ts += list(clock + local)
                ps += list(pos)
                vs += list(vel)
                clock += duration
                if fa != fb or fa != "depot":
                    legs.append(Leg.model_validate({
                        "from": fa, "to": fb, "raw_path": [tuple(a), tuple(b)],
                        "length": float(np.linalg.norm(b - a)), "planned_time": duration,
                        "duration": duration, "max_curvature": 0.0, "min_clearance": 0.0}))
            if hold > 0:
                local = np.arange(dt, hold + 1e-9, dt)
                ts += list(clock + local)
                ps += [b.copy() for _ in local]
                vs += [np.zeros(3) for _ in local]
                clock += hold
        traj = Trajectory(t=ts, position=[tuple(map(float, q)) for q in ps],
                          velocity=[tuple(map(float, q)) for q in vs])
        uav_plans.append(UavPlan(uav=uav_id, tasks=list(order), route_cost=clock, realised_duration=clock,
                                 legs=legs, trajectory=traj))
    makespan = max((u.realised_duration for u in uav_plans), default=0.0)
    total = sum(u.realised_duration for u in uav_plans)
    return Plan(mission=mission.name, objective=ObjectiveValue(F=total + mission.objective.beta * makespan,
                                                               makespan=makespan, total_cost=total,
                                                               imbalance_cv=0.0), uavs=uav_plans)
