"""Re-planning when vehicles drop out mid-mission: stages 2 and 3 again, from the fleet's current state.

The dropped vehicles' unserved tasks, and the still-flying vehicles' own remaining tasks, are
re-allocated among the vehicles still flying (``replan``). Each such vehicle's current position is a
new start node: its matrix row 0 holds the travel times (eq. 9) from there, its budget (eq. 5) is its
endurance left, its remaining route is the warm start, and its route ends at the depot as before.
Stage 1 plans only the new pairs (start -> task, start -> depot); every task-to-task path comes from
the ``PathStore`` the plan was made with. Stage 3 smooths and time-scales each changed route from the
current position and deconflicts it against the vehicles whose plans did not change: their remaining
trajectories are fixed obstacles in time, so a changed vehicle waits (hovers where it is) until its
whole new flight keeps the separation. See docs/replanning.md.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline

from planner.context import PlanContext
from planner.fleet import evaluate_routes, solve_routes
from planner.fleet.embedding import horizontal_positions
from planner.fleet.feasibility import feasibility_mask
from planner.fleet.instance import FleetArrays, to_arrays
from planner.fleet.routing import improve
from planner.fleet.search import default_time_limit, ruin_and_recreate, work_budget
from planner.fleet.solution import Solution, insert_unassigned, repair_budgets
from planner.model import (
    UAV,
    Leg,
    Mission,
    ObjectiveValue,
    Plan,
    Task,
    Trajectory,
    UavPlan,
    Unassigned,
)
from planner.paths.matrix import build_pairwise_paths
from planner.paths.pathdb import MemoryPathStore, PathStore
from planner.paths.travel import FleetProblem, SharedTravelTimes
from planner.paths.types import PairwisePaths
from planner.pipeline import contract_leg
from planner.settings import PlannerSettings, SmoothingSettings, merged
from planner.smoothing.batch import LegCache, leg_key, smooth_all
from planner.smoothing.curve import Curve
from planner.smoothing.deconflict import _Airspace, _samples, separation
from planner.smoothing.leg import leg_problem
from planner.smoothing.stage import flown_through_stops, fly_through_tangents
from planner.smoothing.timescale import time_scale
from planner.smoothing.trajectory import TimedRoute
from planner.smoothing.types import LegProblem, SmoothedLeg
from planner.world import World, certify, certify_many

FloatArray = NDArray[np.float64]

SAME_POINT = 0.5
"""A vehicle within this many metres of a node is at that node (its start row is the node's row)."""
REPAIR_ROUNDS = 2
"""Stage 2 is re-run with the realised leg times when a changed route breaks its endurance left."""
STAGE2_SHARE = 0.5
"""Share of stage 2's stand-alone default time limit for the re-plan's search (as in the pipeline)."""
MAX_WAIT = 600.0
"""The longest a changed vehicle is held where it is, seconds, before its schedule is given up."""


@dataclass(frozen=True)
class VehicleState:
    """Where a vehicle is now, on the mission clock, and what it still has to do."""

    uav: str
    position: tuple[float, float, float]  # local ENU metres, the mission's frame
    time: float  # seconds on the mission clock (plan t = 0 at the common start)
    endurance_left: float  # seconds of flight left (battery / endurance minus reserve)
    served: frozenset[str]  # task ids already served
    remaining: tuple[str, ...]  # its remaining planned task ids, in order
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # where on its own plan's clock it is (None: at ``time``): a vehicle behind its plan (mission mode) flies
    # the rest of its plan from there, so an unchanged vehicle's remaining trajectory is shifted by time - plan_time
    plan_time: float | None = None
    # seconds it holds where it is before it goes on (mission mode: the GCS releases the fleet so that every
    # unchanged vehicle is as late on its plan as the latest one); its remaining trajectory starts that much later
    hold: float = 0.0


@dataclass(frozen=True)
class Replan:
    """The re-planned mission: a full Plan, what changed, where the tasks went, what could not be placed."""

    plan: Plan
    changed: tuple[str, ...]
    reassigned: dict[str, str]
    unplaceable: list[Unassigned]
    timings: dict[str, float]


@dataclass(frozen=True)
class ReplanOptions:
    """How far the re-plan may reach.

    ``change_cost`` (seconds of F, eq. 6) is charged per vehicle whose plan changes when choosing
    between the candidate re-allocations, so a vehicle is re-planned (and re-uploaded) only where it
    pays; 0 takes the lowest F whatever it touches. ``time_limit`` is stage 2's search time.
    """

    change_cost: float = 30.0
    time_limit: float | None = None
    timing_tolerance: float = 0.0
    """Seconds either way a flight may run off its re-planned clock (mission mode): each changed flight keeps
    the separation from every other flight's positions over that window, not only at the same instant."""


# ----------------------------------------------------------------------------------------------
# States from a plan (for benches, tests and vehicles without telemetry)


def task_times(up: UavPlan) -> list[tuple[str, float, float]]:
    """(task, arrival, departure) on the mission clock of every task of a UAV's plan, from its legs."""
    t = up.departure_delay if up.trajectory is None else float(up.trajectory.t[0])
    out: list[tuple[str, float, float]] = []
    for leg in up.legs:
        t += leg.duration
        if leg.to != "depot":
            out.append((leg.to, t, t + leg.hold))
        t += leg.hold
    return out


def state_from_plan(mission: Mission, up: UavPlan, t: float) -> VehicleState:
    """The state the plan puts a UAV in at mission time ``t`` (position interpolated on its trajectory)."""
    uav = _uav(mission, up.uav)
    depot = tuple(float(v) for v in mission.depot.position)
    if up.trajectory is None or not up.trajectory.t:
        return VehicleState(up.uav, (depot[0], depot[1], depot[2]), t, uav.endurance, frozenset(), ())
    tr = up.trajectory
    ts = np.asarray(tr.t)
    pos = np.asarray(tr.position)
    vel = np.asarray(tr.velocity)
    p = [float(np.interp(t, ts, pos[:, k])) for k in range(3)]
    v = [float(np.interp(t, ts, vel[:, k])) if ts[0] <= t <= ts[-1] else 0.0 for k in range(3)]
    flown = max(0.0, min(t, float(ts[-1])) - float(ts[0]))
    served = frozenset(task for task, _, dep in task_times(up) if dep <= t + 1e-9)
    remaining = tuple(x for x in up.tasks if x not in served)
    return VehicleState(up.uav, (p[0], p[1], p[2]), t, uav.endurance - flown, served, remaining,
                        (v[0], v[1], v[2]))


def states_at(mission: Mission, plan: Plan, t: float) -> dict[str, VehicleState]:
    """Every UAV's state at mission time ``t`` as the plan has it."""
    return {up.uav: state_from_plan(mission, up, t) for up in plan.uavs}


def _uav(mission: Mission, uid: str) -> UAV:
    for u in mission.fleet:
        if u.id == uid:
            return u
    raise ValueError(f"states: UAV {uid!r} is not in the mission's fleet")


# ----------------------------------------------------------------------------------------------
# The re-plan


BRAKE_SHARE = 0.9
"""Share of its acceleration limit a moving vehicle brakes with before a changed flight starts."""
MOVING = 0.2
"""m/s: a vehicle slower than this is at rest (its new flight starts where it is)."""


@dataclass(frozen=True)
class _Brake:
    """A moving vehicle's straight stop ahead along its velocity, before its changed flight: the new
    flight starts at rest at ``stop``, ``steps`` samples of ``dt`` after the re-plan time (position
    and velocity continuous with the flight it is on; it hovers at ``stop`` for the rest of the last step)."""

    start: FloatArray
    velocity: FloatArray
    decel: float
    steps: int
    dt: float
    clearance: float = math.inf  # of the stopping segment, metres

    @property
    def speed(self) -> float:
        return float(np.linalg.norm(self.velocity))

    @property
    def time(self) -> float:
        """Seconds from the re-plan time to rest."""
        return self.speed / self.decel

    @property
    def duration(self) -> float:
        """Seconds from the re-plan time to the new flight's start (whole samples)."""
        return self.steps * self.dt

    @property
    def stop(self) -> FloatArray:
        out: FloatArray = self.start + self.velocity * (self.time / 2.0)
        return out

    def state(self, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Position and velocity at times tau after the re-plan time."""
        tt = np.clip(tau, 0.0, self.time)[:, None]
        unit = self.velocity / max(self.speed, 1e-12)
        pos: FloatArray = self.start + unit * (self.speed * tt - 0.5 * self.decel * tt * tt)
        vel: FloatArray = unit * (self.speed - self.decel * tt)
        return pos, vel


def _brake(st: VehicleState, uav: UAV, world: World, mission: Mission, dt: float) -> _Brake | None:
    """The stop of a moving vehicle (None at rest, or where the straight stop would leave the margin:
    then its new flight starts from rest where it is, a velocity step the autopilot absorbs)."""
    v = np.asarray(st.velocity, dtype=np.float64)
    speed = float(np.linalg.norm(v))
    if speed < MOVING:
        return None
    decel = BRAKE_SHARE * uav.max_accel
    start = np.asarray(st.position, dtype=np.float64)
    out = _Brake(start, v, decel, math.ceil(speed / decel / dt - 1e-9), dt)
    cert = certify(world, np.vstack([start, out.stop]), mission.safety_margin, mission.ceiling_of(uav))
    return replace(out, clearance=float(cert.min_clearance)) if cert.ok else None


@dataclass
class _Problem:
    """The re-plan's instance: pool tasks (node 1..P), the candidates, and their start nodes."""

    mission: Mission
    now: float  # the mission clock of the re-plan: every changed flight starts here
    pool: list[str]  # task ids, mission order; node i + 1
    candidates: list[str]  # fleet order
    dropped: set[str]
    states: dict[str, VehicleState]
    start_node: dict[str, int]  # candidate -> node of ``sub`` it starts at (0, a pool task, or its own)
    airborne: dict[str, bool]
    brakes: dict[str, _Brake]  # the candidates that are moving: where and when they come to rest
    warm: list[list[int]]  # per candidate: [0, remaining..., 0] in pool nodes
    sub: Mission  # depot, pool tasks, then one pseudo task per candidate start not at a node
    legs: LegCache  # every leg smoothed so far (the plan's own legs first, ``_flown_legs``)
    shift: dict[str, float]  # per vehicle with a ``plan_time``: seconds it will be behind its plan (with its hold)
    unplaceable: dict[str, str] = field(default_factory=dict)

    @property
    def ids(self) -> list[str]:
        return ["depot", *self.pool]

    def origin(self, uid: str) -> FloatArray:
        """Where the candidate's new flight starts: its stop if it is moving, else its position."""
        b = self.brakes.get(uid)
        return b.stop if b is not None else np.asarray(self.states[uid].position, dtype=np.float64)

    def lead_time(self, uid: str) -> float:
        """Seconds from the re-plan time to the start of the candidate's new flight (its braking)."""
        b = self.brakes.get(uid)
        return b.duration if b is not None else 0.0

    def start_name(self, c: int) -> str:
        node = self.start_node[self.candidates[c]]
        return self.ids[node] if node <= len(self.pool) else f"@{self.candidates[c]}"


def replan(
    mission: Mission,
    plan: Plan,
    states: Mapping[str, VehicleState],
    dropped: set[str],
    settings: PlannerSettings | None = None,
    path_store: PathStore | None = None,
    options: ReplanOptions | None = None,
) -> Replan:
    """Re-allocate the dropped vehicles' unserved tasks among the vehicles still flying (module doc).

    ``states`` holds the vehicles' current states on the mission clock; every changed flight starts
    at the latest state time. A vehicle with no state, or one that has landed, keeps its plan and
    takes no new task. A dropped vehicle's unserved tasks are those of its plan and its state's
    ``remaining`` (a plan re-planned before has it idle). ``path_store`` should be the one the plan
    was made with (then only the pairs from the new start nodes are planned). Every unserved task of
    the pool ends on a route or in ``unplaceable`` with its reason. Deterministic for the settings' seed.
    """
    s = merged(settings or PlannerSettings(), mission.planner)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    world = World.from_mission(mission)
    prob = _problem(mission, plan, states, dropped, world, s.smoothing)
    if not prob.candidates or not prob.pool:
        return _finish(plan, prob, {}, [], {}, timings, t0, None, None)
    t = time.perf_counter()
    pairwise = _stage1(prob, plan, world, s, path_store if path_store is not None else MemoryPathStore())
    timings["stage1"] = time.perf_counter() - t
    rounds = _Rounds(plan, prob, pairwise, world, s, options or ReplanOptions(), timings)
    instance, routes, lost, smoothed, schedule = rounds.settle()
    for x, why in lost.items():
        prob.unplaceable[prob.ids[x]] = why
    new_plans = {prob.candidates[c]: _uav_plan(prob, instance, c, routes[c], sm, schedule.wait.get(c, 0.0),
                                                 s.smoothing.sample_dt) for c, sm in smoothed.items()}
    reassigned = {prob.ids[x]: prob.candidates[c] for c, r in enumerate(routes) for x in r[1:-1]
                  if prob.ids[x] not in prob.states[prob.candidates[c]].remaining}
    return _finish(plan, prob, new_plans, rounds.warnings, reassigned, timings, t0,
                   evaluate_routes(instance, routes), schedule.min_separation)


@dataclass
class _Rounds:
    """Stage 2, stage 3 and deconfliction of the changed routes, again with more vehicles kept on their
    plans (``frozen``) while a changed route breaks its endurance left or finds no separation-keeping wait."""

    plan: Plan
    prob: _Problem
    pairwise: _Stage1
    world: World
    s: PlannerSettings
    opts: ReplanOptions
    timings: dict[str, float]
    warnings: list[str] = field(default_factory=list)
    frozen: dict[int, str] = field(default_factory=dict)  # candidates kept on their old plan, and why

    def settle(self) -> tuple[FleetProblem, list[list[int]], dict[int, str], dict[int, _Smoothed | None], _Schedule]:
        """(instance, routes, tasks left out with why, smoothed changed routes, their schedule)."""
        base = _instance(self.prob, self.pairwise)
        limit = self.opts.time_limit or STAGE2_SHARE * default_time_limit(base.n_tasks)
        while True:
            instance, routes, lost, smoothed, over = _route_and_smooth(
                base, self.prob, self.pairwise, self.world, self.frozen, self.s, self.opts, limit, self.timings,
                self.warnings)
            for c, sm in over.items():
                self.frozen[c] = (f"the re-planned route of {self.prob.candidates[c]} took {sm.duration:.1f} s "
                                  f"after smoothing, over its endurance left {instance.budget[c]:.1f} s")
            if over:
                continue
            schedule = self._deconflict(smoothed, [float(b) for b in instance.budget])
            if not schedule.failed:
                break
            self.frozen.update(schedule.failed)
        for c, why in self.frozen.items():
            self.warnings.append(f"re-plan: {self.prob.candidates[c]} keeps its plan: {why}")
        return instance, routes, lost, smoothed, schedule

    def _deconflict(self, smoothed: Mapping[int, _Smoothed | None], budget: list[float]) -> _Schedule:
        t = time.perf_counter()
        out = _deconflict(self.plan, self.prob, smoothed, self.s.smoothing.min_separation,
                          self.s.smoothing.sample_dt, budget, self.opts.timing_tolerance)
        self.timings["deconfliction"] = self.timings.get("deconfliction", 0.0) + time.perf_counter() - t
        return out


def _route_and_smooth(
    base: FleetProblem, prob: _Problem, pairwise: _Stage1, world: World, frozen: Mapping[int, str],
    s: PlannerSettings, opts: ReplanOptions, limit: float, timings: dict[str, float], warnings: list[str],
) -> tuple[FleetProblem, list[list[int]], dict[int, str], dict[int, _Smoothed | None], dict[int, _Smoothed]]:
    """Stage 2 then stage 3 of the changed routes, re-routed with the realised leg times (up to
    ``REPAIR_ROUNDS``) while a smoothed route breaks its endurance left: (instance, routes, tasks left
    out, smoothed routes, those still over their endurance)."""
    instance = base
    for attempt in range(REPAIR_ROUNDS + 1):
        t = time.perf_counter()
        routes, lost = _allocate(instance, prob, frozen, s, opts, limit if attempt == 0 else limit / 4)
        timings["stage2"] = timings.get("stage2", 0.0) + time.perf_counter() - t
        t = time.perf_counter()
        smoothed = {c: _smooth(prob, pairwise, instance, world, c, r, s)
                    for c, r in enumerate(routes) if r != prob.warm[c]}
        timings["stage3"] = timings.get("stage3", 0.0) + time.perf_counter() - t
        over = {c: sm for c, sm in smoothed.items() if sm is not None and sm.duration > instance.budget[c] + 1e-6}
        if not over or attempt == REPAIR_ROUNDS:
            break
        warnings.append(f"re-plan: {', '.join(prob.candidates[c] for c in over)} broke the endurance left after "
                        f"smoothing; re-routing with the realised leg times (round {attempt + 1})")
        instance = _with_realised(instance, smoothed)
    return instance, routes, lost, smoothed, over


def _problem(mission: Mission, plan: Plan, states: Mapping[str, VehicleState], dropped: set[str], world: World,
             settings: SmoothingSettings) -> _Problem:
    """Who can still fly, which tasks are left, and each candidate's start node and warm route."""
    fleet = {u.id: u for u in mission.fleet}
    unknown = sorted((set(states) | set(dropped)) - set(fleet))
    if unknown:
        raise ValueError(f"states / dropped: UAVs {unknown} are not in the mission's fleet")
    by_uav = {up.uav: up for up in plan.uavs}
    now = max((st.time for st in states.values()), default=0.0)
    served: set[str] = set()
    for uid, up in by_uav.items():
        st = states.get(uid)
        served |= set(st.served) if st is not None else {x for x, _, dep in task_times(up) if dep <= now + 1e-9}
    candidates = _candidates(mission, by_uav, states, dropped, now)
    owners = [*candidates, *sorted(dropped)]
    wanted = {x for uid in owners for x in (*(by_uav[uid].tasks if uid in by_uav else ()),
                                            *(states[uid].remaining if uid in states else ()))
              if x not in served}
    pool = [t.id for t in mission.tasks if t.id in wanted]
    index = {x: i + 1 for i, x in enumerate(pool)}
    tasks = {t.id: t for t in mission.tasks}
    start_node: dict[str, int] = {}
    airborne: dict[str, bool] = {}
    brakes: dict[str, _Brake] = {}
    extra: list[Task] = []
    for uid in candidates:
        start_node[uid] = _start(mission, states[uid], fleet[uid], world, settings.sample_dt, pool, uid, airborne,
                                 brakes, extra)
    warm = [[0, *(index[x] for x in states[uid].remaining if x in index), 0] for uid in candidates]
    sub = mission.model_copy(update={"tasks": [tasks[x] for x in pool] + extra,
                                     "fleet": [fleet[uid] for uid in candidates]})
    out = _Problem(mission, now, pool, candidates, set(dropped), {uid: states[uid] for uid in candidates},
                   start_node, airborne, brakes, warm, sub, _flown_legs(mission, plan, world, settings),
                   {uid: st.time - st.plan_time + st.hold for uid, st in states.items() if st.plan_time is not None})
    if not candidates:
        for x in pool:
            out.unplaceable[x] = "no vehicle is still flying that could take it"
    return out


def _candidates(mission: Mission, by_uav: Mapping[str, UavPlan], states: Mapping[str, VehicleState],
                dropped: set[str], now: float) -> list[str]:
    """The UAVs that can take tasks (fleet order): reporting, not dropped, planned, and not landed with
    nothing left to do."""
    candidates: list[str] = []
    for u in mission.fleet:
        st = states.get(u.id)
        mine = by_uav.get(u.id)
        if st is None or u.id in dropped or mine is None:
            continue
        landed = mine.trajectory is not None and now >= mine.trajectory.t[-1] - 1e-9
        if landed and not st.remaining:
            continue
        candidates.append(u.id)
    return candidates


def _start(mission: Mission, st: VehicleState, uav: UAV, world: World, dt: float, pool: list[str], uid: str,
           airborne: dict[str, bool], brakes: dict[str, _Brake], extra: list[Task]) -> int:
    """One candidate's start node: the depot (0) on the ground, else the pool task it is at after braking,
    else a new ``@uid`` node appended to ``extra``; ``airborne`` and ``brakes`` filled in."""
    depot = np.asarray(mission.depot.position, dtype=np.float64)
    tasks = {t.id: t for t in mission.tasks}
    p = np.asarray(st.position, dtype=np.float64)
    airborne[uid] = float(np.linalg.norm(p - depot)) > SAME_POINT
    b = _brake(st, uav, world, mission, dt) if airborne[uid] else None
    if b is not None:
        brakes[uid] = b
        p = b.stop
    at = 0 if not airborne[uid] else next(
        (i + 1 for i, x in enumerate(pool) if np.linalg.norm(np.asarray(tasks[x].position) - p) <= SAME_POINT), None)
    if at is None:
        at = len(pool) + 1 + len(extra)
        here = (float(p[0]), float(p[1]), float(p[2]))
        extra.append(Task.model_construct(id=f"@{uid}", position=here, service_time=0.0, geo=None))
    return at


# ----------------------------------------------------------------------------------------------
# Stage 1: the pool's paths from the store, the new pairs from each start


@dataclass(frozen=True)
class _Stage1:
    """The pool's pairwise paths (``pool``) and, per candidate starting between nodes, its row of travel
    times to every pool node (``rows[c][j]``, None forbidden) and the paths behind them."""

    pool: PairwisePaths
    rows: dict[int, FloatArray]  # (P+1,) seconds, NaN forbidden
    starts: dict[int, dict[int, FloatArray]]

    def path(self, c: int, p: int, q: int) -> FloatArray:
        """Candidate c's raw path p -> q (p beyond the pool's nodes: from its start)."""
        if p >= self.pool.problem.n_tasks + 1:
            if q not in self.starts[c]:
                raise ValueError(f"candidate {c} has no certified path from where it is to node {q} (0 = the depot): "
                                 "its start is inside the margin-inflated obstacles or the ground's margin")
            return self.starts[c][q]
        return self.pool.paths[(self.pool.geometry_class[c], p, q)]


LEAD_SPACING = 10.0
"""Metres between the seed vertices taken from a vehicle's own planned trajectory (refinement pulls them taut)."""


def _stage1(prob: _Problem, plan: Plan, world: World, s: PlannerSettings, store: PathStore) -> _Stage1:
    """Stage 1 for the re-plan: every pool pair from the store (planned only where missing) and the new
    start -> node pairs.

    A start between nodes is where the vehicle flies its plan towards its next node, so each new
    pair is seeded by the vehicle's own planned trajectory from there to the next node, then the
    stored path on to the target (straight where in line of sight), pulled taut by stage 1's
    certified refinement and certified at the margin. A start whose seeds do not certify (a
    vehicle off its plan) is planned like any pair, by ``build_pairwise_paths`` (roadmap seeds).
    """
    n_pool = len(prob.pool)
    pool_mission = prob.sub.model_copy(update={"tasks": prob.sub.tasks[:n_pool]})
    pairwise = build_pairwise_paths(pool_mission, s.paths, seed=s.seed, context=PlanContext(world=world, store=store))
    rows: dict[int, FloatArray] = {}
    starts: dict[int, dict[int, FloatArray]] = {}
    fallback: list[int] = []
    by_uav = {up.uav: up for up in plan.uavs}
    for c, uid in enumerate(prob.candidates):
        if prob.start_node[uid] <= n_pool:
            continue
        got = _seeded_row(prob, by_uav[uid], pairwise, world, s, c)
        if got is None:
            fallback.append(c)
        else:
            rows[c], starts[c] = got
    if fallback:
        keep = [prob.start_node[prob.candidates[c]] - 1 for c in fallback]
        sub = prob.sub.model_copy(update={"tasks": [*prob.sub.tasks[:n_pool], *(prob.sub.tasks[k] for k in keep)]})
        full = build_pairwise_paths(sub, s.paths, seed=s.seed, context=PlanContext(world=world, store=store))
        for k, c in enumerate(fallback):
            node = n_pool + 1 + k
            rows[c] = full.problem.times.matrix(c)[node, : n_pool + 1].copy()
            cls = full.geometry_class[c]
            starts[c] = {q: full.paths[(cls, node, q)] for q in range(n_pool + 1) if (cls, node, q) in full.paths}
    return _Stage1(pairwise, rows, starts)


def _seeded_row(prob: _Problem, up: UavPlan, pairwise: PairwisePaths, world: World, s: PlannerSettings,
                c: int) -> tuple[FloatArray, dict[int, FloatArray]] | None:
    """Candidate c's certified paths and eq. 9 times from its start to every pool node, seeded along its
    own plan (``_stage1``); None when a seed fails certification (the caller plans those pairs afresh)."""
    from planner.paths.motion import travel_times

    uid = prob.candidates[c]
    st = prob.states[uid]
    n1 = len(prob.pool) + 1
    index = {x: i + 1 for i, x in enumerate(prob.pool)}
    nxt = next((index[x] for x in st.remaining if x in index), 0)
    st0 = prob.states[uid]
    behind = st0.time - st0.plan_time if st0.plan_time is not None else 0.0
    lead = _lead(up, prob.origin(uid), prob.now + prob.lead_time(uid) - behind, nxt, prob)
    if lead is None:
        return None
    uav = prob.sub.fleet[c]
    margin, ceiling = prob.mission.safety_margin, prob.mission.ceiling_of(uav)
    nodes = np.asarray(prob.sub.node_positions()[:n1], dtype=np.float64)  # depot, then the pool
    start = prob.origin(uid)
    planning = margin + s.paths.extra_clearance
    clear = world.clearance(np.vstack([start[None, :], nodes]))
    need = np.maximum(np.minimum(np.minimum(clear[0], clear[1:]), planning), margin)
    straight = world.segment_is_clear(np.repeat(start[None, :], n1, axis=0), nodes, need)
    seeds = _seeds(pairwise.paths, pairwise.geometry_class[c], start, nodes, straight, lead, nxt)
    lines = _certified_lines(world, seeds, straight, need, margin, ceiling)
    if lines is None:
        return None
    tau = travel_times(lines, [uav])[0]
    row: FloatArray = np.where(np.isfinite(tau), tau, np.nan)
    return row, dict(enumerate(lines))


def _seeds(paths: Mapping[tuple[str, int, int], FloatArray], cls: str, start: FloatArray, nodes: FloatArray,
           straight: NDArray[np.bool_], lead: FloatArray, nxt: int) -> list[FloatArray]:
    """The seed path from the start to each node: straight where clear, else the planned lead to the next
    node followed by the certified path on from it."""
    seeds: list[FloatArray] = []
    for q in range(len(nodes)):
        if straight[q]:
            seeds.append(np.vstack([start, nodes[q]]))
        elif q == nxt:
            seeds.append(lead)
        else:
            on = paths.get((cls, nxt, q))
            if on is None:
                seeds.append(np.vstack([start, nodes[q]]))  # forbidden from the next node: let certification say
                continue
            seeds.append(np.vstack([lead, on[1:]]))
    return seeds


def _certified_lines(world: World, seeds: list[FloatArray], straight: NDArray[np.bool_], need: FloatArray,
                     margin: float, ceiling: float) -> list[FloatArray] | None:
    """The seeds with the bent ones refined, each certified (a refined path that fails falls back to its
    seed); None when a seed itself fails certification."""
    from planner.paths.matrix import REFINE_ROUNDS, REFINE_TRIES
    from planner.paths.roadmap import refine

    bent = [q for q in range(len(seeds)) if not straight[q]]
    refined = refine(world, [seeds[q] for q in bent], need[bent], ceiling, REFINE_ROUNDS, REFINE_TRIES)
    lines = list(seeds)
    for q, line in zip(bent, refined, strict=True):
        lines[q] = line
    certs = certify_many(world, lines, margin, ceiling, exact=False)
    for q, cert in enumerate(certs):
        if not cert.ok:
            raw = certify(world, seeds[q], margin, ceiling)
            if not raw.ok:
                return None
            lines[q] = seeds[q]
    return lines


def _lead(up: UavPlan, origin: FloatArray, now: float, nxt: int, prob: _Problem) -> FloatArray | None:
    """The vehicle's planned trajectory from its position to its next node (vertices every LEAD_SPACING m),
    starting at its reported position; None when the plan has no trajectory there."""
    tr = up.trajectory
    if tr is None or len(tr.t) < 2:
        return None
    target = np.asarray(prob.sub.node_positions()[nxt], dtype=np.float64)
    ts = np.asarray(tr.t)
    pos = np.asarray(tr.position)
    ahead = pos[ts > now]
    if not len(ahead):
        return None
    reach = np.flatnonzero(np.linalg.norm(ahead - target, axis=1) <= SAME_POINT)
    if not len(reach):
        return None
    path = np.vstack([origin, ahead[: reach[0]], target])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.unique(np.concatenate([[0], np.searchsorted(arc, np.arange(LEAD_SPACING, arc[-1], LEAD_SPACING)),
                                     [len(path) - 1]]))
    out: FloatArray = path[keep]
    return out


def _instance(prob: _Problem, stage1: _Stage1) -> FleetProblem:
    """Per candidate, the pool's matrix with row 0 from its start node (eq. 9 times), budget its endurance left."""
    n1 = len(prob.pool) + 1
    pool = stage1.pool.problem
    times = np.empty((len(prob.candidates), n1, n1))
    for c, uid in enumerate(prob.candidates):
        times[c] = pool.times.matrix(c)[:n1, :n1]
        start = prob.start_node[uid]
        times[c, 0] = stage1.rows[c] if start > len(prob.pool) else pool.times.matrix(c)[start, :n1]
        times[c, 0, 0] = 0.0  # the idle route [0, 0] costs nothing
    return FleetProblem(
        times=SharedTravelTimes(times, np.arange(len(prob.candidates), dtype=np.intp)),
        service=pool.service[:n1].copy(),
        budget=np.array([max(0.0, prob.states[uid].endurance_left - prob.lead_time(uid)) for uid in prob.candidates]),
        beta=pool.beta, nodes=tuple(prob.ids), uavs=tuple(prob.candidates),
        positions=None if pool.positions is None else pool.positions[:n1].copy(),
    )


def _with_realised(problem: FleetProblem, smoothed: Mapping[int, _Smoothed | None]) -> FleetProblem:
    """The problem with every flown leg's time raised to its time after smoothing."""
    return problem.with_legs({(c, p, q): seconds for c, sm in smoothed.items() if sm is not None
                              for (p, q), seconds in sm.leg_times.items()})


def _restricted(problem: FleetProblem, keep: list[int], nodes: list[int]) -> FleetProblem:
    """The problem over some candidates (``keep``) and some nodes (``nodes``, 0 first)."""
    idx = np.asarray(nodes, dtype=np.intp)
    dense = np.stack([problem.times.matrix(c)[np.ix_(idx, idx)] for c in keep])
    return FleetProblem(
        times=SharedTravelTimes(dense, np.arange(len(keep), dtype=np.intp)), service=problem.service[idx].copy(),
        budget=problem.budget[np.asarray(keep, dtype=np.intp)].copy(), beta=problem.beta,
        uavs=None if problem.uavs is None else tuple(problem.uavs[c] for c in keep),
        positions=None if problem.positions is None else problem.positions[idx].copy(),
    )


def _allocate(instance: FleetProblem, prob: _Problem, frozen: Mapping[int, str], s: PlannerSettings,
              opts: ReplanOptions, limit: float) -> tuple[list[list[int]], dict[int, str]]:
    """Routes for every candidate (frozen ones keep their warm route) and the tasks placed nowhere, with why.

    The best, by (tasks placed, F + ``change_cost`` per changed vehicle), of: the warm routes with the
    orphaned tasks inserted where F grows least; that improved by ruin-and-recreate on F (eq. 6) for
    the search share of ``limit``; the paper's full stage 2 from scratch (partition, routing,
    exchange refinement of eq. 16-21) on the same instance.
    """
    free = [c for c in range(len(prob.candidates)) if c not in frozen]
    taken = {x for c in frozen for x in prob.warm[c][1:-1]}
    nodes = [0, *(x for x in range(1, instance.n_tasks + 1) if x not in taken)]
    routes = [list(r) for r in prob.warm]
    if not free:
        return routes, {x: "no vehicle still flying can take it" for x in nodes[1:] if
                        not any(x in r for r in routes)}
    sub = _restricted(instance, free, nodes)
    local = {x: k for k, x in enumerate(nodes)}
    warm_routes = [[local[x] for x in prob.warm[c]] for c in free]
    fa = to_arrays(sub)
    mask = feasibility_mask(fa)
    options = _allocations(sub, fa, mask, warm_routes, s, limit)

    def key(sol: Solution) -> tuple[int, float]:
        changed = sum(r != w for r, w in zip(sol.routes, warm_routes, strict=True))
        return len(sol.unassigned), sol.objective(fa.beta) + opts.change_cost * changed

    best = min(options, key=key)
    for k, c in enumerate(free):
        routes[c] = [nodes[x] for x in best.routes[k]]
    lost = {nodes[x]: _reason(why) for x, why in best.unassigned.items()}
    for x in fa.tasks:
        if not mask[:, x].any():
            lost[nodes[x]] = ("no vehicle still flying can serve it within its endurance left (its cheapest "
                              "sortie from a vehicle's position to it and home is longer)")
    return routes, lost


def _allocations(sub: FleetProblem, fa: FleetArrays, mask: NDArray[np.bool_], warm_routes: list[list[int]],
                 s: PlannerSettings, limit: float) -> list[Solution]:
    """The candidate allocations of ``_allocate``: the warm start repaired, it searched, stage 2 from scratch."""
    warm = _warm_start(fa, mask, warm_routes)
    options = [warm]
    if fa.n_tasks > 1:
        rng = np.random.default_rng(s.seed)
        y = horizontal_positions(sub, fa)
        iterations = work_budget(fa, limit).search_iterations
        options.append(ruin_and_recreate(fa, warm, y, mask, rng, iterations, lambda *_: None))
        cold = solve_routes(sub, "paper-full", s.fleet, seed=s.seed)  # from scratch (no search: cheap)
        cold_sol = Solution.from_routes(fa, cold.routes)
        cold_sol.unassigned = {int(u.task): u.reason for u in cold.unassigned}
        options.append(cold_sol)
    return options


def _warm_start(fa: FleetArrays, mask: NDArray[np.bool_], warm_routes: list[list[int]]) -> Solution:
    """Every candidate's remaining route, the orphaned tasks inserted where F grows least, touched routes
    improved by the directed local search, budgets repaired."""
    kept = {x for r in warm_routes for x in r[1:-1]}
    warm = Solution.from_routes(fa, warm_routes)
    warm.unassigned = {x: ORPHANED for x in fa.tasks if x not in kept}
    insert_unassigned(fa, warm, fa.beta, mask)
    for k, r in enumerate(warm.routes):
        if r != warm_routes[k]:
            warm.set_route(fa, k, improve(fa.arc[k], r))
    repair_budgets(fa, warm, fa.beta, mask)
    return warm


ORPHANED = "no vehicle still flying can add it to its route within its endurance left"


def _reason(why: str) -> str:
    return why if why == ORPHANED else f"re-plan stage 2: {why}"


@dataclass(frozen=True)
class _Smoothed:
    """One changed vehicle's new flight: legs, their time scaling, and any hover before the first leg."""

    legs: list[SmoothedLeg]
    timed: TimedRoute
    pre_hold: float  # hover at the start before the first leg (the service of the task it is at), seconds
    route: list[int]  # the flown nodes in re-plan numbering (node 0 first: the start; last: the depot)
    names: list[str]  # the flown nodes' ids (``@uav`` for a start between nodes)
    leg_times: dict[tuple[int, int], float]

    @property
    def duration(self) -> float:
        return self.pre_hold + self.timed.duration


def _smooth(prob: _Problem, stage1: _Stage1, instance: FleetProblem, world: World, c: int,
            route: list[int], s: PlannerSettings) -> _Smoothed | None:
    """Stage 3 of one changed route from the vehicle's start, as ``smooth_uav`` smooths a route (stops where
    a node has a service time, tangents through the others), each leg smoothed once (``_smooth_legs``).

    None for a vehicle on the ground at the depot that is left with nothing to fly.
    """
    uid = prob.candidates[c]
    start = prob.start_node[uid]
    nodes = [start, *route[1:]]  # the sub-mission's nodes flown; re-plan node 0 leaves from the start
    flown = list(route)
    names = [prob.start_name(c), *(prob.ids[x] for x in route[1:])]
    pre_hold = 0.0
    if nodes[0] == nodes[1]:  # at the depot with nothing to do, or at the task it is to serve first
        if len(nodes) == 2:
            return None
        pre_hold = float(instance.service[route[1]])
        nodes, flown, names = nodes[1:], flown[1:], names[1:]
    raw = [np.asarray(stage1.path(c, p, q), dtype=np.float64) for p, q in itertools.pairwise(nodes)]
    service = [0.0] + [float(instance.service[q]) for q in nodes[1:]]
    legs, timed = _smooth_legs(prob, world, prob.sub.fleet[c], raw, service, s)
    leg_times = {pq: prof.duration for pq, prof in zip(itertools.pairwise(flown), timed.profiles, strict=True)}
    return _Smoothed(legs, timed, pre_hold, flown, names, leg_times)


def _smooth_legs(prob: _Problem, world: World, uav: UAV, raw: list[FloatArray], service: list[float],
                 s: PlannerSettings) -> tuple[list[SmoothedLeg], TimedRoute]:
    """``smooth_uav``'s stage 3 of one route (stops, fly-through tangents, time scaling), each leg through the
    re-plan's ``LegCache`` (``planner.smoothing.batch``): a leg the plan or an earlier round of this re-plan
    smoothed with the same problem is taken as it was certified; only new legs are smoothed."""
    stops = [k == 0 or k == len(raw) or service[k] > 0 for k in range(len(raw) + 1)]
    tangents = fly_through_tangents(raw, stops)
    problems = [_leg_problem(prob.mission, world, uav, raw[k], tangents[k], tangents[k + 1]) for k in range(len(raw))]
    legs = smooth_all(problems, s.smoothing, cache=prob.legs)
    profiles = time_scale([leg.curve for leg in legs], uav, flown_through_stops(legs, stops))
    return legs, TimedRoute(profiles, [*service[1:-1], 0.0])


def _leg_problem(mission: Mission, world: World, uav: UAV, raw: FloatArray, start: FloatArray | None,
                 end: FloatArray | None) -> LegProblem:
    """One leg's smoothing problem as stage 3 poses it (the UAV's curvature limit and ceiling, the mission's bounds)."""
    ceiling = mission.ceiling_of(uav)
    lo = np.asarray(mission.bounds.min, dtype=np.float64)
    hi = np.asarray(mission.bounds.max, dtype=np.float64)
    hi[2] = ceiling
    return leg_problem(raw, world, mission.safety_margin, ceiling, max_curvature=uav.max_curvature,
                       start_tangent=start, end_tangent=end, bounds=(lo, hi))


def _as_smoothed(leg: Leg, uav: UAV, margin: float) -> SmoothedLeg:
    """A leg of the plan (a certified cubic B-spline, no fallback) as stage 3's smoothed leg."""
    assert leg.spline is not None
    curve = Curve(BSpline(np.asarray(leg.spline.knots, dtype=np.float64),
                          np.asarray(leg.spline.control_points, dtype=np.float64), leg.spline.degree))
    raw = np.asarray(leg.raw_path, dtype=np.float64)
    return SmoothedLeg(method="reused", curve=curve, raw=raw, length=leg.length,
                       raw_length=float(np.linalg.norm(np.diff(raw, axis=0), axis=1).sum()),
                       max_curvature=leg.max_curvature, min_clearance=leg.min_clearance, certified_margin=margin,
                       fallback=None, repairs=0, curvature_over_limit=leg.max_curvature > uav.max_curvature + 1e-9,
                       tangents_kept=True, compute_time=0.0)


def _flown_legs(mission: Mission, plan: Plan, world: World, settings: SmoothingSettings) -> LegCache:
    """A ``LegCache`` holding the plan's smoothed legs under their smoothing problems (the tangents from the
    plan's raw paths as in ``smooth_uav``): the ones a re-planned route may take as they are (cubic,
    certified, no fallback shape, tangents kept)."""
    fleet = {u.id: u for u in mission.fleet}
    service = {t.id: t.service_time for t in mission.tasks}
    out = LegCache()
    for up in plan.uavs:
        uav = fleet.get(up.uav)
        if uav is None or not up.legs or any(leg.from_.startswith("@") or leg.to.startswith("@") for leg in up.legs):
            continue
        raw = [np.asarray(leg.raw_path, dtype=np.float64) for leg in up.legs]
        stops = [k == 0 or k == len(raw) or service.get(up.legs[k - 1].to, 0.0) > 0 for k in range(len(raw) + 1)]
        tangents = fly_through_tangents(raw, stops)
        for k, leg in enumerate(up.legs):
            if leg.spline is None or leg.spline.degree != 3 or leg.fallback:
                continue
            problem = _leg_problem(mission, world, uav, raw[k], tangents[k], tangents[k + 1])
            key = leg_key(problem, settings)
            if out.get(key, problem) is None:
                out.put(key, problem, _as_smoothed(leg, uav, mission.safety_margin))
    return out


# ----------------------------------------------------------------------------------------------
# Deconfliction against the fixed flights


@dataclass
class _Schedule:
    wait: dict[int, float]  # per changed candidate: the hover where it is before its new flight, seconds
    failed: dict[int, str]
    min_separation: float  # from now on, over every flight still in the air (inf: never two airborne)


def _fixed_grid(plan: Plan, keep: Sequence[str], t0: float, dt: float, length: int,
                shift: Mapping[str, float]) -> FloatArray:
    """(length, len(keep), 3) positions of the unchanged flights every dt from t0 (NaN: on the ground), each
    ``shift[uav]`` seconds behind its plan (a vehicle that is late flies the rest of its plan late)."""
    by_uav = {up.uav: up for up in plan.uavs}
    grid = np.full((length, len(keep), 3), np.nan)
    for j, uid in enumerate(keep):
        tr = by_uav[uid].trajectory
        if tr is None or len(tr.t) < 2:
            continue
        t = t0 + np.arange(length) * dt - shift.get(uid, 0.0)
        ts = np.asarray(tr.t)
        pos = np.asarray(tr.position)
        inside = (t >= ts[0]) & (t <= ts[-1])
        for k in range(3):
            grid[inside, j, k] = np.interp(t[inside], ts, pos[:, k])
    return grid


def _offsets(tolerance: float, dt: float) -> tuple[list[int], float]:
    """The time offsets (in samples) at which each flight is kept clear for a ``tolerance`` of timing error
    either way, at most 1 s apart, and that spacing in seconds (0: the same instant only)."""
    if tolerance <= 0:
        return [0], 0.0
    n = math.ceil(tolerance - 1e-9)
    step = max(1, round(tolerance / n / dt))
    return [k * step for k in range(-n, n + 1)], step * dt


def _shifted(track: FloatArray, k: int) -> FloatArray:
    """A flight's samples ``k`` samples late (k > 0: it holds its first position longer) or early (k < 0)."""
    if k >= 0:
        return np.concatenate([track[:1].repeat(k, axis=0), track])
    return track[-k:]


def _deconflict(plan: Plan, prob: _Problem, smoothed: Mapping[int, _Smoothed | None], min_sep: float,
                dt: float, budget: Sequence[float], tolerance: float = 0.0) -> _Schedule:
    """Each changed flight, longest first, waits where it is the least multiple of 0.5 s at which it keeps
    ``min_sep`` from every unchanged flight and every changed one placed before it, at every instant
    (samples every dt keep ``min_sep + (v_i + v_j) dt / 2``, as in stage 3's deconfliction), and over
    ``tolerance`` seconds of timing error either way (each other flight placed at offsets up to 1 s apart,
    the radius grown by the distance it covers between two)."""
    flights = {c: sm for c, sm in smoothed.items() if sm is not None}
    changed = sorted(flights, key=lambda c: (-flights[c].duration, c))
    moving = {prob.candidates[c] for c in smoothed}
    keep = [up.uav for up in plan.uavs if up.uav not in moving and up.uav not in prob.dropped]
    own = {c: _own_samples(flights[c], dt) for c in changed}
    head = {c: _brake_samples(prob, prob.candidates[c]) for c in changed}
    offsets, spacing = _offsets(tolerance, dt)
    length = max([len(o) + len(head[c]) for c, o in own.items()] + [1]) + int(MAX_WAIT / dt) + 1 + offsets[-1]
    speeds = {u.id: u.max_speed for u in prob.mission.fleet}
    air = _Airspace(length, (len(keep) + len(changed)) * len(offsets))
    slots = itertools.count()
    placed: list[int] = []
    speed: list[float] = []
    for k in offsets:
        fixed = _fixed_grid(plan, keep, prob.now, dt, length, {u: prob.shift.get(u, 0.0) + k * dt for u in keep})
        for j, uid in enumerate(keep):
            placed.append(next(slots))
            air.put(placed[-1], 0, fixed[:, j])
            speed.append(speeds[uid])
    wait: dict[int, float] = {}
    failed: dict[int, str] = {}
    for c in changed:
        v = speeds[prob.candidates[c]]
        radius = min_sep + (v + np.asarray(speed)) * dt / 2.0 + np.asarray(speed) * spacing / 2.0
        got = _wait(prob, c, flights[c], head[c], own[c], air, placed, radius, dt, budget[c])
        if isinstance(got, str):
            failed[c] = got
            continue
        n, track = got
        for k in offsets:
            placed.append(next(slots))
            air.put(placed[-1], 0, _shifted(track, k))
            speed.append(v)
        wait[c] = n * dt
    return _Schedule(wait, failed, separation(air.grid[:, _same_instant(offsets, len(keep), changed, failed)]))


def _same_instant(offsets: list[int], n_keep: int, changed: list[int], failed: Mapping[int, str]) -> list[int]:
    """The slots holding each placed flight at offset 0 (its re-planned clock): the unchanged flights are
    placed offset by offset, each changed one at all its offsets in a row."""
    zero = offsets.index(0)
    fixed = [zero * n_keep + j for j in range(n_keep)]
    start = len(offsets) * n_keep
    ok = [c for c in changed if c not in failed]
    return fixed + [start + i * len(offsets) + zero for i in range(len(ok))]


def _wait(prob: _Problem, c: int, sm: _Smoothed, head: FloatArray, samples: FloatArray, air: _Airspace,
          placed: list[int], radius: FloatArray, dt: float, budget: float) -> tuple[int, FloatArray] | str:
    """(samples waited, the flight's track from now) of the least hover (in the air) or wait (on the ground),
    in steps of 0.5 s, at which the changed flight keeps ``radius`` from every placed one; else why not."""
    aloft = prob.airborne[prob.candidates[c]]
    step = max(1, round(0.5 / dt))
    n = 0
    while True:
        hover = samples[:1].repeat(n, axis=0) if aloft else np.full((n, 3), np.nan)
        track = np.concatenate([head, hover, samples])
        if not placed or air.first_conflict(0, placed, np.nan_to_num(track, nan=1e12), radius) is None:
            return n, track
        n += step
        if n * dt > MAX_WAIT or sm.duration + n * dt > budget + 1e-6:
            return (f"no separation-keeping schedule for {prob.candidates[c]} within its endurance left "
                    f"(it would have to wait {n * dt:.1f} s)")


def _brake_samples(prob: _Problem, uid: str) -> FloatArray:
    """A moving candidate's positions every dt from the re-plan time while it brakes ((0, 3) at rest)."""
    b = prob.brakes.get(uid)
    if b is None:
        return np.zeros((0, 3))
    return b.state(np.arange(b.steps, dtype=np.float64) * b.dt)[0]


def _own_samples(sm: _Smoothed, dt: float) -> FloatArray:
    """A changed flight's positions every dt from its start: the hover at a task it serves first, its legs."""
    legs = _samples(sm.timed, dt)
    pre = math.ceil(sm.pre_hold / dt - 1e-9)
    out: FloatArray = np.concatenate([legs[:1].repeat(pre, axis=0), legs])
    return out


# ----------------------------------------------------------------------------------------------
# The result


def _uav_plan(prob: _Problem, instance: FleetProblem, c: int, route: list[int], sm: _Smoothed | None,
              wait: float, dt: float) -> UavPlan:
    """The changed vehicle's new plan from its state: legs from its position, trajectory on the mission clock.

    The trajectory starts at the re-plan time (``now``) where the vehicle is in the air (it hovers
    there for ``wait`` plus any service of the task it is at), at take-off where it is on the ground;
    ``departure_delay`` is the mission time it leaves its position.
    """
    uid = prob.candidates[c]
    if sm is None:
        return UavPlan(uav=uid, tasks=[], route_cost=0.0, departure_delay=prob.now)
    hold0 = wait + sm.pre_hold
    lead = prob.lead_time(uid)
    timed = TimedRoute(sm.timed.profiles, sm.timed.holds, prob.now + lead + hold0)
    traj = timed.sample(dt)
    zero = (0.0, 0.0, 0.0)
    if prob.airborne[uid] and hold0 > 0:
        pre_t = [float(x) for x in prob.now + lead + np.arange(0.0, hold0 - 1e-9, dt)]
        traj = Trajectory(t=pre_t + traj.t, position=[traj.position[0]] * len(pre_t) + traj.position,
                          velocity=[zero] * len(pre_t) + traj.velocity,
                          acceleration=None if traj.acceleration is None else [zero] * len(pre_t) + traj.acceleration)
    legs = []
    b = prob.brakes.get(uid)
    if b is not None:
        traj, brake_leg = _braking(b, prob.now, uid, sm.names[0], traj)
        legs.append(brake_leg)
    for k, (leg, prof) in enumerate(zip(sm.legs, timed.profiles, strict=True)):
        p, q = sm.route[k], sm.route[k + 1]
        legs.append(contract_leg(sm.names[k], sm.names[k + 1], leg, prof.duration, instance.travel(c, p, q) or 0.0,
                                 timed.holds[k]))
    cost = sum(instance.travel(c, p, q) or 0.0 for p, q in itertools.pairwise(route))
    cost += sum(float(instance.service[x]) for x in route if x != 0)
    duration = lead + hold0 + timed.duration
    return UavPlan(uav=uid, tasks=[prob.ids[x] for x in route[1:-1]], route_cost=cost, realised_duration=duration,
                   departure_delay=prob.now + lead + hold0,
                   over_budget=duration > prob.states[uid].endurance_left + 1e-6, legs=legs,
                   trajectory=traj)


def _braking(b: _Brake, now: float, uid: str, first: str, traj: Trajectory) -> tuple[Trajectory, Leg]:
    """The braking to rest from ``now`` put before ``traj``, and its leg from the vehicle to ``first``."""
    zero = (0.0, 0.0, 0.0)
    tau = np.arange(b.steps, dtype=np.float64) * b.dt
    bp, bv = b.state(tau)
    acc = -b.decel * b.velocity / max(b.speed, 1e-12)
    ba = [tuple(map(float, acc)) if x < b.time else zero for x in tau]
    traj = Trajectory(t=[float(x) for x in now + tau] + traj.t,
                      position=[(float(a), float(c), float(d)) for a, c, d in bp] + traj.position,
                      velocity=[(float(a), float(c), float(d)) for a, c, d in bv] + traj.velocity,
                      acceleration=None if traj.acceleration is None else [*ba, *traj.acceleration])
    stop = float(np.linalg.norm(b.stop - b.start))
    leg = Leg.model_validate({
        "from": f"@{uid}", "to": first,
        "raw_path": [tuple(map(float, b.start)), tuple(map(float, b.stop))], "spline": None, "length": stop,
        "planned_time": b.time, "duration": b.duration, "max_curvature": 0.0,
        "min_clearance": b.clearance, "fallback": "braking to rest before the new flight",
        "hold": 0.0,
    })
    return traj, leg


def _finish(plan: Plan, prob: _Problem, new_plans: dict[str, UavPlan], warnings: list[str],
            reassigned: dict[str, str], timings: dict[str, float], t0: float, objective: ObjectiveValue | None,
            min_separation: float | None) -> Replan:
    """The full Plan: unchanged UAVs as they were, changed ones new, dropped ones idle from now on."""
    uavs = []
    notes = list(warnings)
    for up in plan.uavs:
        if up.uav in new_plans:
            uavs.append(new_plans[up.uav])
        elif up.uav in prob.dropped:
            uavs.append(UavPlan(uav=up.uav, tasks=[], route_cost=0.0, departure_delay=prob.now))
            notes.append(f"re-plan: {up.uav} dropped out at t = {prob.now:.1f} s")
        else:
            uavs.append(up)
    placed = {x for up in uavs if up.uav not in prob.dropped for x in up.tasks}
    for x in prob.pool:  # every unserved task is on a route or reported: never lost in silence
        if x not in placed:
            prob.unplaceable.setdefault(x, "re-plan: on no vehicle's route after stage 2 (no reason given)")
    unplaceable = [Unassigned(task=x, reason=prob.unplaceable[x]) for x in prob.pool if x in prob.unplaceable]
    timings["total"] = time.perf_counter() - t0
    out = plan.model_copy(update={
        "uavs": uavs, "unassigned": [*plan.unassigned, *unplaceable],
        "objective": objective if objective is not None else plan.objective,
        "timings": {k: round(v, 4) for k, v in timings.items()},
        "min_separation": min_separation if min_separation is not None else plan.min_separation,
        "warnings": [*plan.warnings, *notes],
    })
    changed = tuple(up.uav for up in plan.uavs if up.uav in new_plans)
    return Replan(out, changed, reassigned, unplaceable, dict(timings))
