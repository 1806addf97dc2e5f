"""Stage 3 for a whole plan: eq. 22 route geometry, per-leg smoothing, time scaling, endurance
re-check and fleet deconfliction (``smooth_routes``, the public entry point)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.model import UAV, Mission, Routes
from planner.parallel import Executor, SerialExecutor
from planner.paths.types import PairwisePaths
from planner.progress import Progress, no_progress
from planner.settings import SmoothingSettings
from planner.smoothing.batch import LegCache, smooth_all
from planner.smoothing.curve import Curve
from planner.smoothing.deconflict import Deconfliction, deconflict
from planner.smoothing.leg import leg_problem, smooth_legs
from planner.smoothing.timescale import LegProfile, time_scale
from planner.smoothing.trajectory import TimedRoute
from planner.smoothing.types import LegProblem, SmoothedLeg
from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]

UAVS_PER_CHUNK = 8  # UAVs per unit of parallel time scaling
FLY_THROUGH_COS = 0.5  # a node where the raw path turns by more than 60 degrees is a stop


@dataclass(frozen=True)
class UavTrajectory:
    """Stage 3's result for one UAV: its route, the smoothed legs and the deconflicted timed route
    (``None`` for an idle UAV), and whether the flown duration breaks its endurance."""

    route: list[int]
    legs: list[SmoothedLeg]
    timed: TimedRoute | None
    over_budget: bool = False
    budget: float = math.inf  # the UAV's endurance, seconds


@dataclass(frozen=True)
class SmoothingResult:
    """What stage 3 returns: one ``UavTrajectory`` per UAV (fleet order), the closest approach, the
    makespan increase of deconfliction and the warnings. The pipeline builds the contract from it."""

    uavs: list[UavTrajectory]
    min_separation: float
    makespan_increase: float
    warnings: list[str]
    deconfliction: Deconfliction | None = None

    @property
    def legs(self) -> list[list[SmoothedLeg]]:
        return [t.legs for t in self.uavs]

    @property
    def timed(self) -> list[TimedRoute | None]:
        return [t.timed for t in self.uavs]

    @property
    def over_budget(self) -> list[int]:
        """Indices of the UAVs whose flown duration breaks their endurance."""
        return [u for u, t in enumerate(self.uavs) if t.over_budget]

    @property
    def overrun(self) -> float:
        """The largest share by which a UAV's flown duration breaks its endurance (0: none does)."""
        return max((t.timed.duration / t.budget - 1.0 for t in self.uavs if t.over_budget and t.timed is not None),
                   default=0.0)

    @property
    def realised_leg_times(self) -> dict[tuple[int, int, int], float]:
        """``[(u, p, q)]``: the flown time of leg p -> q of UAV u, the input to re-route with (stage 2
        again) when a UAV is over budget."""
        return {
            (u, t.route[k], t.route[k + 1]): prof.duration
            for u, t in enumerate(self.uavs) if t.timed is not None
            for k, prof in enumerate(t.timed.profiles)
        }


def _direction(v: FloatArray) -> FloatArray:
    out: FloatArray = v / max(float(np.linalg.norm(v)), 1e-300)
    return out


def route_paths(pairwise: PairwisePaths, u: int, route: list[int]) -> list[FloatArray]:
    """Eq. 22: the stored raw path of every leg of the route (concatenated, they are R_u)."""
    cls = pairwise.geometry_class[u]
    out = []
    for p, q in itertools.pairwise(route):
        path = pairwise.paths.get((cls, p, q))
        if path is None:
            why = pairwise.reasons.get((cls, p, q), "no stored path")
            raise ValueError(f"routes[{u}]: leg {p}->{q} has no raw path for geometry class {cls!r} ({why})")
        out.append(np.asarray(path, dtype=np.float64))
    return out


def fly_through_tangents(paths: list[FloatArray], stops: list[bool]) -> list[FloatArray | None]:
    """Per node, the common tangent where the UAV flies through (bisector of the raw directions)."""
    tangents: list[FloatArray | None] = [None] * (len(paths) + 1)
    for k in range(1, len(paths)):
        if stops[k]:
            continue
        u_in = _direction(paths[k - 1][-1] - paths[k - 1][-2])
        u_out = _direction(paths[k][1] - paths[k][0])
        if float(u_in @ u_out) < FLY_THROUGH_COS:
            stops[k] = True
            continue
        tangents[k] = _direction(u_in + u_out)
    return tangents


def _validate(mission: Mission, pairwise: PairwisePaths, routes: Routes) -> None:
    m, n = len(mission.fleet), len(mission.tasks)
    if len(routes.routes) != m:
        raise ValueError(f"routes: {len(routes.routes)} routes for a fleet of {m} UAVs")
    if len(pairwise.geometry_class) != m:
        raise ValueError(f"pairwise.geometry_class: {len(pairwise.geometry_class)} entries for {m} UAVs")
    for u, r in enumerate(routes.routes):
        if len(r) < 2 or r[0] != 0 or r[-1] != 0:
            raise ValueError(f"routes[{u}]: a route must start and end at the depot (node 0), got {r}")
        bad = [i for i in r if not 0 <= i <= n]
        if bad:
            raise ValueError(f"routes[{u}]: node indices {bad} outside 0..{n}")


@dataclass(frozen=True)
class _RouteLegs:
    """One UAV's legs to smooth and where it must stop (node k: ``stops[k]``), before smoothing."""

    problems: list[LegProblem]
    stops: list[bool]


def _route_legs(mission: Mission, world: ClearanceWorld, pairwise: PairwisePaths, u: int,
                route: list[int]) -> _RouteLegs | None:
    """The leg problems of UAV u's route (eq. 22's raw paths, fly-through tangents); None if idle."""
    if all(i == 0 for i in route):
        return None
    uav: UAV = mission.fleet[u]
    service = pairwise.problem.service
    paths = route_paths(pairwise, u, route)
    stops = [k == 0 or k == len(route) - 1 or service[route[k]] > 0 for k in range(len(route))]
    tangents = fly_through_tangents(paths, stops)
    ceiling = mission.ceiling_of(uav)
    lo = np.asarray(mission.bounds.min, dtype=np.float64)
    hi = np.asarray(mission.bounds.max, dtype=np.float64)
    hi[2] = ceiling
    problems = [leg_problem(path, world, mission.safety_margin, ceiling, max_curvature=uav.max_curvature,
                            start_tangent=tangents[k], end_tangent=tangents[k + 1], bounds=(lo, hi))
                for k, path in enumerate(paths)]
    return _RouteLegs(problems, stops)


def _stops(mission: Mission, u: int, route: list[int], plan: _RouteLegs,
           legs: list[SmoothedLeg]) -> tuple[list[bool], list[str]]:
    """Where UAV u stops (also where a fly-through was not kept) and the warnings of its legs."""
    uav: UAV = mission.fleet[u]
    stops = list(plan.stops)
    warnings: list[str] = []
    for k, leg in enumerate(legs):
        where = f"{uav.id} leg {route[k]}->{route[k + 1]}"
        if leg.fallback:
            warnings.append(f"{where}: {leg.fallback}")
        if leg.curvature_over_limit:
            warnings.append(f"{where}: the corridor forces curvature {leg.max_curvature:.3f} 1/m above the "
                            f"UAV's limit {uav.max_curvature} 1/m (flown slower there)")
    return flown_through_stops(legs, stops), warnings


def flown_through_stops(legs: list[SmoothedLeg], stops: list[bool]) -> list[bool]:
    """``stops`` with every fly-through node whose two smoothed legs did not both keep its tangent made a
    stop (the curve is only C1 there when they did)."""
    out = list(stops)
    for k in range(1, len(legs)):
        if out[k]:
            continue
        joined = legs[k - 1].tangents_kept and legs[k].tangents_kept
        if not joined or float(legs[k - 1].curve.end_tangent() @ legs[k].curve.start_tangent()) < 1.0 - 1e-9:
            out[k] = True
    return out


def _holds(pairwise: PairwisePaths, route: list[int]) -> list[float]:
    """The hold after each leg: the service time of the node it ends at (none at the depot)."""
    holds = [float(pairwise.problem.service[q]) for q in route[1:]]
    holds[-1] = 0.0
    return holds


@dataclass(frozen=True)
class _Scaling:
    """One UAV's time scaling as a unit of parallel work: its legs' curves, its limits, its stops."""

    uav: UAV
    curves: tuple[Curve, ...]
    stops: tuple[bool, ...]


Profile = tuple[FloatArray, FloatArray, FloatArray]


def _scale(jobs: list[_Scaling]) -> list[list[Profile]]:
    """Top-level (picklable) worker: (s, v, t) of every leg profile of each job (``time_scale``)."""
    return [[(p.s, p.v, p.t) for p in time_scale(j.curves, j.uav, j.stops)] for j in jobs]


def _time_scale_all(jobs: list[_Scaling], executor: Executor | None) -> list[list[Profile]]:
    """Every job's profiles (input order), in chunks of ``UAVS_PER_CHUNK`` on ``executor``."""
    chunks = [jobs[c : c + UAVS_PER_CHUNK] for c in range(0, len(jobs), UAVS_PER_CHUNK)]
    runner = executor if executor is not None and len(chunks) > 1 else SerialExecutor()
    return [profiles for chunk in runner.map(_scale, chunks) for profiles in chunk]


def smooth_uav(
    mission: Mission,
    world: ClearanceWorld,
    pairwise: PairwisePaths,
    u: int,
    route: list[int],
    settings: SmoothingSettings,
    progress: Progress = no_progress,
) -> tuple[list[SmoothedLeg], TimedRoute | None, list[str]]:
    """Smooth and time-scale one UAV's route; idle UAVs ([0, 0]) have no legs."""
    plan = _route_legs(mission, world, pairwise, u, route)
    if plan is None:
        return [], None, []
    legs = smooth_legs(plan.problems, settings.method, settings)
    progress("stage3", len(legs), len(legs))
    stops, warnings = _stops(mission, u, route, plan, legs)
    profiles = time_scale([leg.curve for leg in legs], mission.fleet[u], stops)
    return legs, TimedRoute(profiles, _holds(pairwise, route)), warnings


def _scaling_jobs(
    mission: Mission, routes: Routes, plans: list[_RouteLegs | None], flat: list[SmoothedLeg]
) -> tuple[list[list[SmoothedLeg]], list[str], list[_Scaling]]:
    """Each route's share of the smoothed legs, their warnings, and the time scaling of each busy UAV."""
    all_legs: list[list[SmoothedLeg]] = []
    warnings: list[str] = []
    jobs: list[_Scaling] = []
    at = 0
    for u, (route, plan) in enumerate(zip(routes.routes, plans, strict=True)):
        legs = [] if plan is None else flat[at : at + len(plan.problems)]
        at += len(legs)
        all_legs.append(legs)
        if plan is not None:
            stops, warn = _stops(mission, u, route, plan, legs)
            warnings += warn
            jobs.append(_Scaling(mission.fleet[u], tuple(leg.curve for leg in legs), tuple(stops)))
    return all_legs, warnings, jobs


def _timed_routes(
    pairwise: PairwisePaths,
    routes: Routes,
    plans: list[_RouteLegs | None],
    all_legs: list[list[SmoothedLeg]],
    profiles_per_job: list[list[Profile]],
) -> list[TimedRoute | None]:
    """Each route's legs with their time-scaled profiles and service holds; None for an idle UAV."""
    scaled = iter(profiles_per_job)
    timed: list[TimedRoute | None] = []
    for route, plan, legs in zip(routes.routes, plans, all_legs, strict=True):
        if plan is None:
            timed.append(None)
            continue
        profiles = [LegProfile(leg.curve, sv, v, t) for leg, (sv, v, t) in zip(legs, next(scaled), strict=True)]
        timed.append(TimedRoute(profiles, _holds(pairwise, route)))
    return timed


def smooth_routes(
    mission: Mission,
    world: ClearanceWorld,
    pairwise: PairwisePaths,
    routes: Routes,
    settings: SmoothingSettings,
    progress: Progress = no_progress,
    executor: Executor | None = None,
    cache: LegCache | None = None,
) -> SmoothingResult:
    """Stage 3: the certified, time-scaled and deconflicted trajectories of every UAV's route.

    The legs of all routes are smoothed by ``smooth_all``: on ``executor`` in chunks when given (the
    same plan as in this process), each leg once, and none again that ``cache`` holds (a pipeline's
    repair rounds pass one cache); the routes are then time-scaled on ``executor`` as well.
    """
    _validate(mission, pairwise, routes)
    plans = [_route_legs(mission, world, pairwise, u, route) for u, route in enumerate(routes.routes)]
    problems = [p for plan in plans if plan is not None for p in plan.problems]
    flat = smooth_all(problems, settings, executor, cache, progress)
    all_legs, warnings, jobs = _scaling_jobs(mission, routes, plans, flat)
    timed = _timed_routes(pairwise, routes, plans, all_legs, _time_scale_all(jobs, executor))
    dec = deconflict(timed, [uav.max_speed for uav in mission.fleet], settings.min_separation, settings.sample_dt,
                     endurance=[uav.endurance for uav in mission.fleet])
    uavs = [_deconflicted(mission, u, route, legs, dec, tr, warnings)
            for u, (route, legs, tr) in enumerate(zip(routes.routes, all_legs, timed, strict=True))]
    n_legs = len(problems)
    progress("stage3", n_legs, n_legs)
    sep = dec.min_separation if math.isfinite(dec.min_separation) else 1e9
    if dec.makespan_increase > 0:
        warnings.append(f"deconfliction: departures staggered (max delay {max(dec.delays):.1f} s) and "
                        f"{sum(h > 0 for hs in dec.holds for h in hs)} holds, makespan "
                        f"+{100 * dec.makespan_increase:.2f} %, closest approach {sep:.1f} m")
    return SmoothingResult(uavs, sep, dec.makespan_increase, warnings, dec)


def _deconflicted(mission: Mission, u: int, route: list[int], legs: list[SmoothedLeg], dec: Deconfliction,
                  tr: TimedRoute | None, warnings: list[str]) -> UavTrajectory:
    """UAV u with its departure delay and holds applied and its endurance re-checked (eq. 5 on the
    flown duration); its holds and a broken budget are reported in ``warnings``."""
    if tr is None:
        return UavTrajectory(route, legs, None, budget=mission.fleet[u].endurance)
    tr = dec.apply(u, tr)
    uav, ids = mission.fleet[u], mission.node_ids()
    for k, h in enumerate(dec.holds[u]):
        if h > 0:
            warnings.append(f"deconfliction: {uav.id} holds {h:.1f} s at {ids[route[k + 1]]} before leg "
                            f"{route[k + 1]}->{route[k + 2]} (cheaper in makespan than a later departure)")
    over = tr.duration > uav.endurance
    if over:
        warnings.append(f"{uav.id}: realised duration {tr.duration:.1f} s exceeds the endurance budget "
                        f"{uav.endurance:.1f} s; re-route with realised_leg_times")
    return UavTrajectory(route, legs, tr, over, uav.endurance)
