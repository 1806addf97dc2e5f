"""A small stand-in for ``plan_mission`` for tests of the job machinery (not of the plan).

It reports progress through stages 1-3 like the real pipeline and returns a valid contract Plan:
tasks dealt round-robin, straight legs flown at the UAV's speed. The mission name steers it:
``slow:S`` sleeps S seconds spread over the stages, ``crash`` raises, ``ignore-cancel`` never reports.
"""

from __future__ import annotations

import math
import time
from typing import Any

from planner.model import Leg, Mission, ObjectiveValue, Plan, Trajectory, UavPlan
from planner.progress import Progress, no_progress
from planner.settings import PlannerSettings


def _delay(mission: Mission) -> float:
    if mission.name.startswith("slow:"):
        return float(mission.name.split(":", 1)[1])
    return 0.0


def quick_plan(
    mission: Mission,
    settings: PlannerSettings | None = None,
    progress: Progress = no_progress,
    path_store: Any = None,
    executor: Any = None,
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
                         "url": link["url"]})
        if link["url"].endswith(":9"):
            out[uav] = {"state": "failed", "items_sent": 0, "items_verified": 0, "items_total": n,
                        "error": "no heartbeat from the vehicle", "url": link["url"]}
        else:
            out[uav] = {"state": "verified", "items_sent": n, "items_verified": n, "items_total": n, "error": None,
                        "url": link["url"]}
    return out
