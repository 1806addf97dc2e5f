"""plan_mission: the three stages end to end (paths -> routes -> trajectories) as one typed call."""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import TYPE_CHECKING

import numpy as np

from planner.context import PlanContext
from planner.fleet import evaluate_routes, solve_routes
from planner.fleet.search import default_time_limit
from planner.model import Leg, Mission, Plan, PlanNode, Routes, UavPlan, Unassigned
from planner.parallel import make_executor
from planner.paths.matrix import build_pairwise_paths
from planner.paths.pathdb import LegStore, PathStore
from planner.paths.travel import FleetProblem
from planner.paths.types import PairwisePaths
from planner.progress import Progress, no_progress
from planner.settings import PlannerSettings, merged
from planner.smoothing import SmoothedLeg, SmoothingResult, smooth_routes
from planner.smoothing.batch import LegCache

if TYPE_CHECKING:
    from planner.world.world import World

REPAIR_ROUNDS = 2
"""How often stage 2 is re-run with the realised (smoothed) leg times when a route breaks its budget."""

STAGE2_SHARE = 0.5
"""Share of stage 2's stand-alone default time limit the pipeline gives its first solve (a repair round
gets a quarter of that). The whole pipeline has 3.5 s for stage 2 at 240 tasks, repairs included;
`gcs route` keeps the full default. An explicit ``fleet.time_limit`` is used as it is."""


def plan_mission(
    mission: Mission,
    settings: PlannerSettings | None = None,
    progress: Progress = no_progress,
    context: PlanContext | None = None,
) -> Plan:
    """Plan a validated mission: who flies where, in what order, along which trajectory.

    ``settings`` are the deployment's defaults; the mission's own ``planner`` block overrides them
    (merged here, once). ``context`` carries the mission's world (built here when it has none, then
    passed to every stage), the path store and stage 1's executor.
    """
    s = merged(settings or PlannerSettings(), mission.planner)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    context = (context or PlanContext()).with_world(mission)
    pairwise = build_pairwise_paths(mission, s.paths, progress, context, seed=s.seed)
    timings["stage1"] = time.perf_counter() - t0
    problem, routes, smoothed, warnings = _route_and_smooth(mission, context, pairwise, s, progress, timings)
    return _assemble(mission, pairwise, problem, routes, smoothed, s.smoothing.sample_dt, timings, warnings)


def _route_and_smooth(
    mission: Mission,
    context: PlanContext,
    pairwise: PairwisePaths,
    s: PlannerSettings,
    progress: Progress,
    timings: dict[str, float],
) -> tuple[FleetProblem, Routes, SmoothingResult, list[str]]:
    """Stages 2 and 3, re-routed with the realised leg times while a route breaks its budget
    (at most ``REPAIR_ROUNDS`` times); the last routing problem, its routes and trajectories.
    Stage 3 fans out on the context's executor (default: the settings' workers)."""
    problem = pairwise.problem
    warnings: list[str] = []
    limit = s.fleet.time_limit or STAGE2_SHARE * default_time_limit(problem.n_tasks)
    stage3_executor = context.executor or make_executor(s.paths.workers)
    world = context.world_of(mission)
    legs = leg_cache(world, context.store)
    for attempt in range(REPAIR_ROUNDS + 1):
        t1 = time.perf_counter()
        routes = solve_routes(
            problem, s.fleet.method, s.fleet, seed=s.seed, time_limit=limit if attempt == 0 else limit / 4,
            progress=progress,
        )
        timings["stage2"] = timings.get("stage2", 0.0) + time.perf_counter() - t1
        t2 = time.perf_counter()
        smoothed = smooth_routes(mission, world, pairwise, routes, s.smoothing, progress=progress,
                                 executor=stage3_executor, cache=legs)
        timings["stage3"] = timings.get("stage3", 0.0) + time.perf_counter() - t2
        over = [mission.fleet[u].id for u in smoothed.over_budget]
        if not over or attempt == REPAIR_ROUNDS:
            break
        warnings.append(
            f"routes of {', '.join(over)} broke their budgets after smoothing; re-routing with the realised "
            f"leg times (repair round {attempt + 1})"
        )
        problem = problem.with_legs(smoothed.realised_leg_times)  # re-route with the realised leg times
        # and leave stage 2 the slack stage 3 lacked: its other legs are still stage 1's estimates
        problem = dataclasses.replace(problem, budget=problem.budget * (1.0 - smoothed.overrun))
    return problem, routes, smoothed, warnings


def leg_cache(world: World, store: PathStore | None) -> LegCache:
    """Stage 3's leg cache for a plan: a repair round smooths only the legs it has not flown before,
    and with a store that keeps legs (``LegStore``) no leg an earlier run over this world smoothed."""
    kept = store if isinstance(store, LegStore) else None
    return LegCache(kept, scope=f"{world.fingerprint}|{world.margin!r}")


def _assemble(
    mission: Mission,
    pairwise: PairwisePaths,
    problem: FleetProblem,
    routes: Routes,
    smoothed: SmoothingResult,
    sample_dt: float,
    timings: dict[str, float],
    warnings: list[str],
) -> Plan:
    """The contract's ``Plan``: F of eq. 6 on the last routing problem, the UAV plans from stage 3. Sampling the
    trajectories is timed as ``assemble`` and counted in ``total`` (at N = 1000 it is seconds)."""
    t = time.perf_counter()
    uavs = uav_plans(mission, pairwise.problem, smoothed, sample_dt)
    timings["assemble"] = time.perf_counter() - t
    timings["total"] = sum(timings[k] for k in ("stage1", "stage2", "stage3", "assemble"))
    ids = mission.node_ids()
    unassigned = [
        Unassigned(task=ids[int(u.task)] if isinstance(u.task, int) else u.task, reason=u.reason)
        for u in routes.unassigned
    ]
    over = [mission.fleet[u].id for u in smoothed.over_budget]
    if over:
        warnings.append(f"still over budget after {REPAIR_ROUNDS} repair rounds: {', '.join(over)}")
    return Plan(
        mission=mission.name,
        origin=mission.origin,
        nodes=plan_nodes(mission),
        objective=evaluate_routes(problem, routes.routes),
        uavs=uavs,
        unassigned=unassigned,
        timings={
            k: round(v, 4) for k, v in ({f"stage1.{k}": v for k, v in pairwise.timings.items()} | timings).items()
        },
        min_separation=smoothed.min_separation,
        warnings=[*warnings, *smoothed.warnings],
    )


def uav_plans(mission: Mission, problem: FleetProblem, smoothed: SmoothingResult, sample_dt: float) -> list[UavPlan]:
    """The contract's ``UavPlan`` of every UAV from stage 3's trajectories; route cost and each leg's
    planned time are stage 1's matrix times (eq. 4, eq. 9), the trajectory is sampled every ``sample_dt``."""
    ids = mission.node_ids()
    out = []
    for u, (uav, flown) in enumerate(zip(mission.fleet, smoothed.uavs, strict=True)):
        route, tr = flown.route, flown.timed
        tasks = [ids[i] for i in route if i != 0]
        cost = sum(problem.travel(u, p, q) or 0.0 for p, q in itertools.pairwise(route))
        cost += sum(float(problem.service[i]) for i in route if i != 0)
        if tr is None:
            out.append(UavPlan(uav=uav.id, tasks=tasks, route_cost=cost))
            continue
        legs = [contract_leg(ids[p], ids[q], leg, prof.duration, problem.travel(u, p, q) or 0.0, hold)
                for (p, q), leg, prof, hold in zip(itertools.pairwise(route), flown.legs, tr.profiles, tr.holds,
                                                    strict=True)]
        out.append(UavPlan(uav=uav.id, tasks=tasks, route_cost=cost, realised_duration=tr.duration,
                           departure_delay=tr.delay, over_budget=flown.over_budget, legs=legs,
                           trajectory=tr.sample(sample_dt)))
    return out


def contract_leg(start: str, end: str, leg: SmoothedLeg, duration: float, planned_time: float, hold: float) -> Leg:
    """The contract's ``Leg`` of a smoothed leg (a cubic spline, or the raw polyline where it is flown as
    one) with its flown duration and the hold after it; ``planner.replan`` builds its legs with it too."""
    return Leg.model_validate({
        "from": start, "to": end,
        "raw_path": [tuple(map(float, w)) for w in leg.raw],
        "spline": leg.curve.to_model() if leg.curve.degree == 3 else None,
        "length": leg.length, "planned_time": planned_time, "duration": duration,
        "max_curvature": leg.max_curvature, "min_clearance": leg.min_clearance, "fallback": leg.fallback,
        "hold": float(hold),
    })


def plan_nodes(mission: Mission) -> list[PlanNode]:
    """Depot and tasks in both forms (local metres, WGS84), so a plan reads without its mission."""
    from planner.geo import GeoFrame

    frame = GeoFrame(mission.origin.lat, mission.origin.lon, mission.origin.alt)
    local = np.asarray(mission.node_positions(), dtype=np.float64)
    g = frame.to_geodetic(local)
    given = [mission.depot.geo, *(t.geo for t in mission.tasks)]
    return [
        PlanNode(id=i, position=tuple(p), lat=float(q[0]), lon=float(q[1]), alt=float(q[2]), geo=geo)
        for i, p, q, geo in zip(mission.node_ids(), local.tolist(), g, given, strict=True)
    ]
