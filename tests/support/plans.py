"""The suite's fixture plans: straight legs with a trapezoidal speed profile, sampled at 0.1 s.

A stand-in for stage 3's time-scaled splines with the same shape of data (legs, a trajectory with
the holds at the tasks in it), so the MAVLink side can be exercised without running the planner;
``quick_plan`` / ``quick_upload`` stand in for the pipeline and the upload in the service's tests
(re-exported by ``tests/gcs/api/standin.py``), and ``home_of`` gives the vehicles' home at the depot.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.geodesy import LocalFrame
from planner.context import PlanContext
from planner.model import UAV, Leg, Mission, ObjectiveValue, Plan, Trajectory, UavPlan
from planner.progress import Progress, no_progress
from planner.scenarios import generate
from planner.settings import PlannerSettings

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE_MISSION = ROOT / "configs" / "missions" / "example.json"
# the example mission's two-UAV split flown by the link and flight tests (depot -> 3 tasks -> depot each)
EXAMPLE_ROUTES = {"uav1": ["t01", "t06", "t04"], "uav2": ["t03", "t05", "t02"]}


def example_mission() -> Mission:
    """``configs/missions/example.json`` (the downtown inspection)."""
    return Mission.model_validate_json(EXAMPLE_MISSION.read_text())


def example_plan(mission: Mission | None = None) -> Plan:
    """The example mission's straight-leg plan at a 30 m cruise altitude (``EXAMPLE_ROUTES``)."""
    return straight_plan(mission or example_mission(), EXAMPLE_ROUTES, cruise_altitude=30.0)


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


# --------------------------------------------------------------------------------------------------
# the service's stand-in pipeline and upload (tests of the job machinery, not of the plan)
#
# ``quick_plan`` reports progress through stages 1-3 like the real pipeline and returns a valid contract
# Plan: tasks dealt round-robin, straight legs flown at the UAV's speed. The mission name steers it:
# ``slow:S`` sleeps S seconds spread over the stages, ``crash`` raises, ``ignore-cancel`` never reports.


def stand_in_mission(name: str, seed: int) -> dict[str, Any]:
    """The demo scenario as a request body, named for the stand-in planner ("slow:2" plans for 2 s)."""
    body: dict[str, Any] = generate("demo", seed).model_dump(mode="json", by_alias=True)
    body["name"] = name
    return body


def _delay(mission: Mission) -> float:
    if mission.name.startswith("slow:"):
        return float(mission.name.split(":", 1)[1])
    return 0.0


def quick_plan(
    mission: Mission,
    settings: PlannerSettings | None = None,
    progress: Progress = no_progress,
    context: PlanContext | None = None,
) -> Plan:
    if mission.name == "crash":
        raise RuntimeError("stand-in planner asked to crash")
    delay = _delay(mission)
    steps = 10
    for stage in ("stage1", "stage2", "stage3"):
        for k in range(steps + 1):
            if mission.name != "ignore-cancel" or k == 0:
                progress(stage, k, steps)
            if delay:
                time.sleep(delay / (3 * (steps + 1)))
    depot = mission.depot.position
    uavs = []
    for i, uav in enumerate(mission.fleet):
        tasks = mission.tasks[i :: len(mission.fleet)]
        points = [depot, *(t.position for t in tasks), depot]
        names = ["depot", *(t.id for t in tasks), "depot"]
        legs, ts, ps, vs = [], [0.0], [depot], [(0.0, 0.0, 0.0)]
        clock = 0.0
        for a, b, na, nb in zip(points, points[1:], names, names[1:], strict=False):
            d = math.dist(a, b)
            dur = d / uav.max_speed if d > 0 else 0.0
            legs.append(Leg(**{"from": na}, to=nb, raw_path=[a, b], spline=None, length=d, planned_time=dur,
                            duration=dur, max_curvature=0.0, min_clearance=10.0))
            for s in (0.5, 1.0):
                ts.append(clock + s * dur + 1e-6 * len(ts))
                ps.append(tuple(a[k] + s * (b[k] - a[k]) for k in range(3)))  # type: ignore[arg-type]
                vs.append((0.0, 0.0, 0.0))
            clock += dur
        uavs.append(UavPlan(uav=uav.id, tasks=[t.id for t in tasks], route_cost=clock, realised_duration=clock,
                            legs=legs, trajectory=Trajectory(t=ts, position=ps, velocity=vs)))
    costs = [u.route_cost for u in uavs]
    return Plan(
        mission=mission.name,
        objective=ObjectiveValue(F=sum(costs) + 0.6 * max(costs), makespan=max(costs), total_cost=sum(costs),
                                 imbalance_cv=0.0),
        uavs=uavs,
        timings={"stage1": delay / 3, "stage2": delay / 3, "stage3": delay / 3},
    )


def quick_upload(plan: Plan, mission: Mission, vehicles: Any, on_vehicle: Any) -> dict[str, dict[str, Any]]:
    """Stand-in upload: every vehicle whose URL port is not 9 'verifies' its items (for API shape tests)."""
    out: dict[str, dict[str, Any]] = {}
    for uav, link in vehicles.items():
        n = sum(len(u.legs) for u in plan.uavs if u.uav == uav) + 2
        on_vehicle(uav, {"state": "uploading", "items_sent": 0, "items_verified": 0, "items_total": n,
                         "url": link.url})
        if link.url.endswith(":9"):
            out[uav] = {"state": "failed", "items_sent": 0, "items_verified": 0, "items_total": n,
                        "error": "no heartbeat from the vehicle", "url": link.url}
        else:
            out[uav] = {"state": "verified", "items_sent": n, "items_verified": n, "items_total": n, "error": None,
                        "url": link.url}
    return out
