"""The matrix builder of stage 1 (section 3.2, eq. 9): certified paths and per-UAV travel-time matrices.

For every geometry class (UAVs sharing margin and ceiling share geometry) and every unordered pair of
mission nodes (depot and tasks) one certified path is planned; the ordered pair q -> p flies it
reversed. Time is per UAV: the motion model of eq. 9 over the directed path, so c(p, q) != c(q, p).
A pair with no feasible path is forbidden (null) with the reason kept.

Engines (``PathSettings.engine``):

- ``roadmap`` (default): a pair in line of sight gets its straight segment; any other pair is seeded
  by the shortest path on the world's corner roadmap and pulled taut by the certified local
  refinement (``planner.paths.roadmap``). A pair the roadmap cannot connect falls back to the
  metaheuristic from a random start. See docs/stage1-geometry.md for why this, and not a full
  50 x 50 DE + E-WOA run per pair, refines the seeds (measured there).
- ``paper``: the paper's setting, one randomly initialised ``population`` x ``iterations`` run of
  ``algorithm`` (DE + E-WOA) on eq. 8 per pair not in line of sight.

Every output path passes ``World.certify`` at the mission's margin and the class ceiling; planning
keeps ``extra_clearance`` above the margin so smoothing has room.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.context import PlanContext
from planner.model import UAV, Mission, PathRecord, PathsFile
from planner.parallel import Executor, ProcessPool
from planner.paths.pathdb import PathStore, StoredPath, pair_keys
from planner.paths.roadmap import RoadmapSettings, attach, build_roadmap, refine, seed_paths
from planner.paths.travel import FleetProblem, SharedTravelTimes
from planner.paths.types import PairKey, PairwisePaths
from planner.progress import Progress, no_progress
from planner.settings import PathSettings
from planner.world import World
from planner.world.certify import certify_many

FloatArray = NDArray[np.float64]

CHUNK = 1000  # pairs per parallel work item (fewer, larger numpy batches; still 20 items on paper-240-24)
REFINE_ROUNDS, REFINE_TRIES = 4, 2  # measured: within 0.1 % of (6, 3) in total length at half the cost


@dataclass(frozen=True)
class GeometryClass:
    """UAVs that share geometry: the same safety margin and ceiling."""

    margin: float
    ceiling: float

    @property
    def name(self) -> str:
        return f"margin{self.margin:g}-ceiling{self.ceiling:g}"


def geometry_classes(mission: Mission) -> list[GeometryClass]:
    """The geometry class of each UAV, in fleet order."""
    return [GeometryClass(mission.safety_margin, mission.ceiling_of(u)) for u in mission.fleet]


def settings_digest(settings: PathSettings, seed: int) -> str:
    """What of the settings shapes a path (not the worker count nor which pairs are planned); the seed
    matters only when random."""
    shape = settings.model_dump(mode="json", exclude={"workers", "granular_neighbours"})
    shape["seed"] = seed if settings.engine == "paper" else None
    return hashlib.sha256(json.dumps(shape, sort_keys=True).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------
# Parallel work items (top-level and picklable: they run in a process pool or on Dask workers)


@dataclass(frozen=True)
class _Item:
    pair: int
    start: FloatArray
    goal: FloatArray
    need: float
    seed: FloatArray | None  # roadmap seed; None for the metaheuristic
    straight: bool
    rng_key: int


@dataclass(frozen=True)
class _Chunk:
    world: World  # pickles as its geometry: a worker process builds it once (``World.__reduce__``)
    margin: float
    ceiling: float
    settings: PathSettings
    seed: int
    items: list[_Item]
    uavs: tuple[tuple[str, UAV], ...] = ()  # one UAV per motion class: eq. 9 times are computed here too


@dataclass
class _Done:
    pair: int
    path: FloatArray | None
    reason: str | None
    times: FloatArray | None = None  # (motion classes, 2): forward, backward


@dataclass
class _ChunkResult:
    done: list[_Done]
    timings: dict[str, float] = field(default_factory=dict)


def _plan_chunk(chunk: _Chunk) -> _ChunkResult:
    """Refine (or search) and certify every pair of one chunk, with its eq. 9 times."""
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    candidates, reasons = _refined(chunk)
    t1 = time.perf_counter()
    _searched(chunk, candidates, reasons)
    t2 = time.perf_counter()
    done = _certified(chunk, candidates, reasons)
    t3 = time.perf_counter()
    with_path = [d for d in done if d.path is not None]
    if with_path and chunk.uavs:
        tau = _times([d.path for d in with_path if d.path is not None], [u for _, u in chunk.uavs])
        for x, d in enumerate(with_path):
            d.times = tau[:, x, :]
    t4 = time.perf_counter()
    timing = {
        "refinement": t1 - t0,
        "metaheuristic": t2 - t1,
        "certification": t3 - t2,
        "travel_time_workers": t4 - t3,
        "worker_cpu": time.process_time() - cpu0,
    }
    return _ChunkResult(done, timing)


def _refined(chunk: _Chunk) -> tuple[dict[int, FloatArray | None], dict[int, str]]:
    """Candidates per pair: roadmap seeds pulled taut by the certified local refinement."""
    seeded = [it for it in chunk.items if it.seed is not None and not it.straight]
    refined = refine(
        chunk.world,
        [it.seed for it in seeded if it.seed is not None],
        np.array([it.need for it in seeded]),
        chunk.ceiling,
        REFINE_ROUNDS,
        REFINE_TRIES,
    )
    candidates: dict[int, FloatArray | None] = {it.pair: None for it in chunk.items}
    for it, p in zip(seeded, refined, strict=True):
        candidates[it.pair] = p
    return candidates, {}


def _searched(chunk: _Chunk, candidates: dict[int, FloatArray | None], reasons: dict[int, str]) -> None:
    """Straight segments where in line of sight; the metaheuristic where no seed exists."""
    for it in chunk.items:
        if it.straight:
            candidates[it.pair] = np.vstack([it.start, it.goal])
        elif it.seed is None:
            candidates[it.pair], why = _metaheuristic(chunk.world, it, chunk)
            if why:
                reasons[it.pair] = why


def _certified(chunk: _Chunk, candidates: dict[int, FloatArray | None], reasons: dict[int, str]) -> list[_Done]:
    """Every candidate certified (a refined one that fails falls back to its raw seed), with reasons."""
    world = chunk.world
    order = [it for it in chunk.items if candidates[it.pair] is not None]
    lines = [candidates[it.pair] for it in order]
    certs = certify_many(world, [p for p in lines if p is not None], chunk.margin, chunk.ceiling, exact=False)
    done: list[_Done] = []
    failed: list[_Item] = []
    for it, line, cert in zip(order, lines, certs, strict=True):
        if cert.ok:
            done.append(_Done(it.pair, line, None))
        elif it.seed is not None and not it.straight:
            failed.append(it)  # the refinement must never lose certification; retry the raw seed
        else:
            done.append(_Done(it.pair, None, f"path failed certification: {cert.reason}"))
    if failed:
        raw = certify_many(world, [it.seed for it in failed if it.seed is not None], chunk.margin, chunk.ceiling)
        for it, cert in zip(failed, raw, strict=True):
            ok = cert.ok and it.seed is not None
            done.append(_Done(it.pair, it.seed if ok else None, None if ok else f"not certified: {cert.reason}"))
    for it in chunk.items:
        if candidates[it.pair] is None:
            done.append(_Done(it.pair, None, reasons.get(it.pair, "no feasible path found")))
    return done


def _times(lines: list[FloatArray], uavs: list[UAV]) -> FloatArray:
    """eq. 9 forward and backward along each line for each UAV: (len(uavs), len(lines), 2), NaN if infinite."""
    from planner.paths.motion import travel_times

    both = travel_times([*lines, *(w[::-1] for w in lines)], uavs)
    tau = np.stack([both[:, : len(lines)], both[:, len(lines) :]], axis=-1)
    tau[~np.isfinite(tau)] = np.nan
    return tau


def _metaheuristic(world: World, it: _Item, chunk: _Chunk) -> tuple[FloatArray | None, str | None]:
    """One run of the configured metaheuristic on eq. 8 from a random start (the paper's engine)."""
    from planner.model import Bounds
    from planner.paths.cost import PathCost
    from planner.paths.metaheuristics import optimise

    s = chunk.settings
    bounds = Bounds(min=tuple(world.bounds_min), max=tuple(world.bounds_max))
    cost = PathCost(world, it.start, it.goal, it.need, chunk.ceiling, bounds, s.weights, s.waypoints, s.risk_distance)
    params: dict[str, float] = {}
    if s.algorithm == "de_ewoa":
        params = {"de_fraction": s.de_fraction, "scale": s.de_scale, "crossover": s.de_crossover}
    rng = np.random.default_rng([chunk.seed, it.rng_key])
    result = optimise(s.algorithm, cost, s.population, s.iterations, rng, None, **params)
    if not cost.is_feasible(result.best_x):
        return None, f"{s.algorithm} ({s.population} x {s.iterations}) found no feasible path"
    return cost.decode(result.best_x), None


# ----------------------------------------------------------------------------------------------
# The builder


TIMING_KEYS = (
    "store_read",
    "roadmap",
    "search",
    "refinement",
    "metaheuristic",
    "certification",
    "parallel_wall",
    "travel_time",
    "travel_time_workers",
    "worker_cpu",
    "store_write",
)


class _Units:
    """Stage 1's progress in pair units (one per unordered pair and geometry class)."""

    def __init__(self, progress: Progress, total: int) -> None:
        self.progress, self.done, self.total = progress, 0, total
        progress("stage1", 0, total)

    def add(self, n: int) -> None:
        self.done += n
        self.progress("stage1", self.done, self.total)


@dataclass(frozen=True)
class _Build:
    """What every step of one stage-1 build reads: the world (and the one planning sees), the nodes,
    the settings, where the work runs, and the timings / progress it reports into."""

    mission: Mission
    world: World
    planning_world: World
    corridor: Corridor | None
    points: FloatArray
    ids: list[str]
    node_clear: FloatArray
    iu: NDArray[np.int64]
    ju: NDArray[np.int64]
    settings: PathSettings
    seed: int
    digest: str
    store: PathStore | None
    executor: Executor
    timings: dict[str, float]
    units: _Units


@dataclass
class _Collected:
    """The build's output so far: certified paths, reasons and the per-kind cost matrices."""

    paths: dict[PairKey, FloatArray]
    reasons: dict[PairKey, str]
    cost: FloatArray  # (kinds, N+1, N+1), NaN until filled


def build_pairwise_paths(
    mission: Mission,
    settings: PathSettings | None = None,
    progress: Progress = no_progress,
    context: PlanContext | None = None,
    seed: int | None = None,
) -> PairwisePaths:
    """Certified paths for the ordered pairs of depot and tasks, and the per-UAV matrices (eq. 9).

    All pairs, or at large N the granular neighbourhood of ``candidate_pairs`` (the rest NaN).

    ``context``: the mission's world (built here when it has none), the store that reuses and keeps
    paths across runs, and the executor the per-pair work fans out on (a local process pool by
    default). ``seed`` defaults to the mission's planner seed.
    """
    t_start = time.perf_counter()
    s = settings or mission.planner.paths
    build = _start(mission, s, progress, context or PlanContext(), mission.planner.seed if seed is None else seed)
    classes = geometry_classes(mission)
    motion = [motion_key(u) for u in mission.fleet]
    # One matrix per kind (geometry class, motion profile), shared by every UAV of that kind.
    kinds = list(dict.fromkeys(zip(classes, motion, strict=True)))
    kind_of = np.array([kinds.index(km) for km in zip(classes, motion, strict=True)], dtype=np.intp)
    n = len(build.points)
    out = _Collected({}, {}, np.full((len(kinds), n, n), np.nan))
    for gc in dict.fromkeys(classes):
        members = [u for u, c in enumerate(classes) if c == gc]
        uavs = {motion[u]: mission.fleet[u] for u in members}
        resolved, flip = _resolve_class(build, gc, uavs)
        t = time.perf_counter()
        _collect(build, gc, resolved, flip, [(k, mk) for k, (c, mk) in enumerate(kinds) if c == gc], out)
        build.timings["travel_time"] += time.perf_counter() - t
    build.units.add(build.units.total - build.units.done)
    problem = _fleet_problem(build, out, kind_of)
    build.timings["total"] = time.perf_counter() - t_start
    return PairwisePaths(problem, [c.name for c in classes], out.paths, out.reasons, build.timings)


def _fleet_problem(build: _Build, out: _Collected, kind_of: NDArray[np.intp]) -> FleetProblem:
    """Stage 2's input from the filled matrices: zero diagonal, NaN (forbidden) wherever no finite time."""
    mission, cost = build.mission, out.cost
    n = cost.shape[1]
    cost[:, np.arange(n), np.arange(n)] = 0.0
    cost[~np.isfinite(cost)] = np.nan
    return FleetProblem(
        times=SharedTravelTimes(cost, kind_of),
        service=np.asarray([0.0, *(task.service_time for task in mission.tasks)], dtype=np.float64),
        budget=np.asarray([u.endurance for u in mission.fleet], dtype=np.float64),
        beta=mission.objective.beta,
        nodes=tuple(build.ids),
        uavs=tuple(u.id for u in mission.fleet),
        positions=build.points,
        reasons=_reason_map(out.reasons, build.ids) or None,
    )


def _start(mission: Mission, s: PathSettings, progress: Progress, context: PlanContext, seed: int) -> _Build:
    """The build's context: the world, its planning corridor, the nodes and their clearance."""
    timings = dict.fromkeys(TIMING_KEYS, 0.0)
    world = context.world_of(mission)
    points = np.asarray(mission.node_positions(), dtype=np.float64)
    corridor = Corridor.around(world, points)
    # Planning sees the corridor's obstacles only; every path is then certified against all of them.
    if corridor is not None:
        timings["corridor_obstacles"] = float(len(corridor.kept))
    iu, ju = candidate_pairs(points, s.granular_neighbours)
    n_classes = len(dict.fromkeys(geometry_classes(mission)))
    return _Build(
        mission, world, world if corridor is None else corridor.world, corridor, points, mission.node_ids(),
        world.clearance(points), iu, ju, s, seed, settings_digest(s, seed), context.store,
        context.executor or ProcessPool(s.workers), timings, _Units(progress, n_classes * len(iu)),
    )


DENSE_BELOW = 300
"""Missions with fewer tasks plan every pair (all presets up to paper-240-24: plans as before)."""
GRANULAR_NEIGHBOURS = 40
"""Each task's nearest tasks planned at and above ``DENSE_BELOW`` tasks (docs/scale.md)."""


def candidate_pairs(points: FloatArray, k: int | None) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The unordered pairs (i < j) stage 1 plans: all of them, or a granular neighbourhood.

    The granular neighbourhood (as PyVRP / HGS restrict their moves) keeps the depot with every task
    and each task with its ``k`` nearest tasks by straight-line distance, either way round; every
    other pair stays NaN (forbidden), so a plan only ever flies certified paths. ``k`` None: all
    pairs below ``DENSE_BELOW`` tasks, else ``GRANULAR_NEIGHBOURS``.
    """
    n = len(points)
    if k is None:
        k = n if n - 1 < DENSE_BELOW else GRANULAR_NEIGHBOURS
    if k >= n - 2:
        iu, ju = np.triu_indices(n, 1)
        return iu.astype(np.int64), ju.astype(np.int64)
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(points[1:]).query(points[1:], k=k + 1)  # itself among them
    a = np.repeat(np.arange(1, n), k)
    b = nearest[:, 1:].ravel().astype(np.int64) + 1
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keep = lo < hi  # two tasks at one position may list each other before themselves
    code = np.unique(np.concatenate([lo[keep] * n + hi[keep], np.arange(1, n)]))  # (0, j) encodes as j
    return (code // n).astype(np.int64), (code % n).astype(np.int64)


def _resolve_class(
    build: _Build, gc: GeometryClass, uavs: dict[str, UAV]
) -> tuple[dict[int, StoredPath], list[bool]]:
    """Every unordered pair's path for one class: blocked nodes, the store, then planning; with times.

    Entries are in the store's orientation (from the endpoint that sorts first), ``flip[k]`` telling
    where that is q -> p: reversed on use only.
    """
    keys = pair_keys(f"{build.world.fingerprint}|{gc.name}|{build.digest}", build.points, build.iu, build.ju)
    flip = [f for _, f in keys]
    resolved = _blocked_pairs(build, gc)
    t = time.perf_counter()
    if build.store is not None:
        stored = build.store.get_many([keys[k][0] for k in range(len(keys)) if k not in resolved])
        for k, (key, _) in enumerate(keys):
            if k not in resolved and key in stored:
                resolved[k] = stored[key]
    build.timings["store_read"] += time.perf_counter() - t
    build.units.add(len(resolved))
    todo = np.array([k for k in range(len(keys)) if k not in resolved], dtype=np.int64)
    changed: set[int] = set()
    if len(todo):
        planned = _plan_pairs(_Pairs(build, gc, todo, uavs))
        if build.corridor is not None:
            t = time.perf_counter()
            planned = build.corridor.certify(planned, gc)
            build.timings["certification"] += time.perf_counter() - t
        for k, sp in planned.items():
            resolved[k] = sp.reversed() if flip[k] else sp
        changed.update(planned)
    t = time.perf_counter()
    changed |= _fill_times(resolved, uavs)
    build.timings["travel_time"] += time.perf_counter() - t
    if build.store is not None and changed:
        t = time.perf_counter()
        build.store.put_many({keys[k][0]: resolved[k] for k in changed})
        build.timings["store_write"] += time.perf_counter() - t
    return resolved, flip


def _blocked_pairs(build: _Build, gc: GeometryClass) -> dict[int, StoredPath]:
    """The pairs touching a node no path of this class can start or end at, with the reason."""
    blocked_node = _node_problems(build.world, build.points, build.ids, build.node_clear, gc)
    out: dict[int, StoredPath] = {}
    if blocked_node:
        for k, (i, j) in enumerate(zip(build.iu.tolist(), build.ju.tolist(), strict=True)):
            why = blocked_node.get(i) or blocked_node.get(j)
            if why:
                out[k] = StoredPath(None, why)
    return out


def _collect(
    build: _Build,
    gc: GeometryClass,
    resolved: dict[int, StoredPath],
    flip: list[bool],
    targets: list[tuple[int, str]],
    out: _Collected,
) -> None:
    """One class's paths (both directions) and reasons into ``out``, its kinds' times into the cost."""
    name = gc.name
    ok: list[int] = []
    for k in range(len(build.iu)):
        sp = resolved[k]
        i, j = int(build.iu[k]), int(build.ju[k])
        if sp.waypoints is None:
            why = sp.reason or "no feasible path"
            out.reasons[(name, i, j)] = why
            out.reasons[(name, j, i)] = why
            continue
        ok.append(k)
        w = sp.waypoints
        out.paths[(name, i, j)], out.paths[(name, j, i)] = (w[::-1], w) if flip[k] else (w, w[::-1])
    if ok:
        _fill_costs(out.cost, resolved, ok, build.iu, build.ju, np.asarray(flip), targets)


CORRIDOR_MIN_OBSTACLES = 400  # worlds with fewer obstacles are planned whole (every preset is)
CORRIDOR_WIDTH = 150.0  # metres around the convex hull of the mission's nodes


@dataclass
class Corridor:
    """The obstacles near the mission, for worlds too big to plan in whole (a city's footprints).

    ``kept`` are the obstacles whose footprint comes within ``width`` of the convex hull of the
    depot and tasks; planning (roadmap, refinement, the workers' certification) sees only them.
    Exactness is kept by ``certify``: a path whose vertices all lie within ``width - margin`` of
    the hull (a convex region, so its segments do too) is farther than the margin from every
    obstacle left out; any other path is certified against the whole world.
    """

    full: World
    world: World
    kept: list[int]
    hull: object  # shapely geometry: the convex hull of the nodes
    width: float

    @classmethod
    def around(cls, world: World, points: FloatArray) -> Corridor | None:
        if world.n_obstacles < CORRIDOR_MIN_OBSTACLES:
            return None
        import shapely

        hull = shapely.MultiPoint(points[:, :2]).convex_hull
        tree = shapely.STRtree([sd.footprint for sd in world.solids])
        kept = sorted(int(k) for k in tree.query(hull, predicate="dwithin", distance=CORRIDOR_WIDTH))
        if len(kept) >= 0.8 * world.n_obstacles:
            return None  # the corridor would be the world
        return cls(world, world.restricted_to(kept), kept, hull, CORRIDOR_WIDTH)

    def certify(self, planned: dict[int, StoredPath], gc: GeometryClass) -> dict[int, StoredPath]:
        """Paths planned in the corridor, certified against the whole world (failures get a reason)."""
        import shapely

        inner = shapely.buffer(self.hull, self.width - gc.margin - 1e-3)
        shapely.prepare(inner)
        outside: list[int] = []
        for k, sp in planned.items():
            if sp.waypoints is not None and not bool(np.all(shapely.contains_xy(inner, sp.waypoints[:, 0],
                                                                                 sp.waypoints[:, 1]))):
                outside.append(k)
        if not outside:
            return planned
        lines = [planned[k].waypoints for k in outside]
        certs = certify_many(self.full, [w for w in lines if w is not None], gc.margin, gc.ceiling, exact=False)
        out = dict(planned)
        for k, cert in zip(outside, certs, strict=True):
            if not cert.ok:
                out[k] = StoredPath(None, f"left the planning corridor and failed certification: {cert.reason}")
        return out


def _reason_map(reasons: dict[PairKey, str], ids: list[str]) -> dict[str, str]:
    """Reasons keyed 'p->q' by node id (the first geometry class's where classes differ)."""
    out: dict[str, str] = {}
    for (_, p, q), why in sorted(reasons.items()):
        out.setdefault(f"{ids[p]}->{ids[q]}", why)
    return out


def _node_problems(
    world: World, points: FloatArray, ids: list[str], clear: FloatArray, gc: GeometryClass
) -> dict[int, str]:
    """Nodes no path of this class can start or end at, and why (every pair touching one is forbidden)."""
    out: dict[int, str] = {}
    inside = world.inside_bounds(points)
    for i, p in enumerate(points):
        if not inside[i]:
            out[i] = f"node {ids[i]} is outside the mission bounds"
        elif p[2] > gc.ceiling + 1e-9:
            out[i] = f"node {ids[i]} at z={p[2]:g} is above the ceiling {gc.ceiling:g} m"
        elif clear[i] < gc.margin:
            out[i] = f"node {ids[i]} is {clear[i]:.2f} m from an obstacle, inside the safety margin {gc.margin:g} m"
    return out


@dataclass(frozen=True)
class _Pairs:
    """The unordered pairs ``todo`` (indices into the build's pair list) of one class to plan."""

    build: _Build
    gc: GeometryClass
    todo: NDArray[np.int64]
    uavs: dict[str, UAV]  # one UAV per motion key of the class: its eq. 9 times are computed too

    @property
    def pi(self) -> NDArray[np.int64]:
        return self.build.iu[self.todo]

    @property
    def pj(self) -> NDArray[np.int64]:
        return self.build.ju[self.todo]


def _plan_pairs(job: _Pairs) -> dict[int, StoredPath]:
    """Plan the given unordered pairs of one class: line of sight, roadmap seeds, then parallel work."""
    b, gc, s = job.build, job.gc, job.build.settings
    pi, pj, points = job.pi, job.pj, b.points
    planning = gc.margin + s.extra_clearance
    need = np.maximum(np.minimum(np.minimum(b.node_clear[pi], b.node_clear[pj]), planning), gc.margin)
    t = time.perf_counter()
    straight = b.planning_world.segment_is_clear(points[pi], points[pj], need)
    b.timings["search"] += time.perf_counter() - t
    seeds = _roadmap_seeds(job, straight, planning)
    items = [
        _Item(int(k), points[pi[x]], points[pj[x]], float(need[x]), seeds[x], bool(straight[x]),
              _stable_int(points[pi[x]], points[pj[x]]))
        for x, k in enumerate(job.todo)
    ]
    # Expensive items first (metaheuristic runs, then long seeds) so the pool's tail is short.
    items.sort(key=lambda it: (it.straight, it.seed is not None, -(0 if it.seed is None else len(it.seed))))
    return _run_chunks(job, items)


def _roadmap_seeds(job: _Pairs, straight: NDArray[np.bool_], planning: float) -> list[FloatArray | None]:
    """Per pair not in line of sight, the roadmap's shortest path as the refinement's seed."""
    b, gc = job.build, job.gc
    seeds: list[FloatArray | None] = [None] * len(job.todo)
    if b.settings.engine != "roadmap" or np.all(straight):
        return seeds
    t = time.perf_counter()
    world = b.planning_world
    rm = build_roadmap(world, planning, gc.ceiling, RoadmapSettings(altitudes=b.settings.roadmap_altitudes))
    att = attach(world, rm, b.points, np.minimum(b.node_clear, planning))
    b.timings["roadmap"] += time.perf_counter() - t
    t = time.perf_counter()
    blocked = np.flatnonzero(~straight)
    ends = np.column_stack([job.pi[blocked], job.pj[blocked]])
    for x, sp in zip(blocked, seed_paths(rm, b.points, att, ends), strict=True):
        seeds[x] = sp
    b.timings["search"] += time.perf_counter() - t
    return seeds


def _run_chunks(job: _Pairs, items: list[_Item]) -> dict[int, StoredPath]:
    """The items in chunks on the executor (the world travels as its geometry), results by pair."""
    b, gc = job.build, job.gc
    motions = tuple(job.uavs)
    chunks = [
        _Chunk(b.planning_world, gc.margin, gc.ceiling, b.settings, b.seed, items[c : c + CHUNK],
               tuple(job.uavs.items()))
        for c in range(0, len(items), CHUNK)
    ]
    out: dict[int, StoredPath] = {}
    t = time.perf_counter()
    for res in b.executor.map(_plan_chunk, chunks):
        for d in res.done:
            out[d.pair] = StoredPath(d.path, d.reason, motions if d.times is not None else (), d.times)
        for name, v in res.timings.items():
            b.timings[name] += v
        b.units.add(len(res.done))
    b.timings["parallel_wall"] += time.perf_counter() - t
    return out


def _stable_int(a: FloatArray, b: FloatArray) -> int:
    """A per-pair integer for the pair's random stream, independent of node order and process."""
    ends = sorted([tuple(np.round(a, 3)), tuple(np.round(b, 3))])
    return int(hashlib.sha256(repr(ends).encode()).hexdigest()[:12], 16)


def motion_key(uav: UAV) -> str:
    """The limits eq. 9 depends on: UAVs with equal keys have equal travel times on every path."""
    return f"v{uav.max_speed:g}a{uav.max_accel:g}c{uav.max_climb_rate:g}d{uav.max_descent_rate:g}k{uav.max_curvature:g}"


def _fill_times(resolved: dict[int, StoredPath], uavs: dict[str, UAV]) -> set[int]:
    """Add the missing eq. 9 times to every path (grouped by what is missing); returns the pairs changed."""
    groups: dict[tuple[str, ...], list[int]] = {}
    for k, sp in resolved.items():
        if sp.waypoints is not None:
            missing = tuple(key for key in uavs if key not in sp.motions)
            if missing:
                groups.setdefault(missing, []).append(k)
    for missing, ks in groups.items():
        tau = _times([resolved[k].waypoints for k in ks], [uavs[key] for key in missing])  # type: ignore[misc]
        for x, k in enumerate(ks):
            resolved[k] = resolved[k].with_times(missing, tau[:, x, :])
    return {k for ks in groups.values() for k in ks}


def _fill_costs(
    cost: FloatArray,
    resolved: dict[int, StoredPath],
    ok: list[int],
    iu: NDArray[np.int64],
    ju: NDArray[np.int64],
    flip: NDArray[np.bool_],
    targets: list[tuple[int, str]],
) -> None:
    """cost[kind, p, q] for the kinds (index, motion key) of one class from the cached times."""
    by_layout: dict[tuple[str, ...], list[int]] = {}
    for k in ok:
        by_layout.setdefault(resolved[k].motions, []).append(k)
    for layout, ks in by_layout.items():
        tau = np.stack([resolved[k].times for k in ks])  # type: ignore[misc]  # (K, len(layout), 2)
        kk = np.asarray(ks)
        p, q, f = iu[kk], ju[kk], flip[kk]
        for kind, mk in targets:
            m = layout.index(mk)
            fwd = np.where(f, tau[:, m, 1], tau[:, m, 0])  # stored orientation runs q -> p where flipped
            bwd = np.where(f, tau[:, m, 0], tau[:, m, 1])
            cost[kind, p, q] = fwd
            cost[kind, q, p] = bwd


def to_paths_file(pairwise: PairwisePaths, mission: Mission) -> PathsFile:
    """The paths file of the contract: one record per ordered pair and geometry class."""
    ids = mission.node_ids()
    records = []
    for (cls, p, q), line in sorted(pairwise.paths.items()):
        length = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
        records.append(
            PathRecord.model_validate(
                {
                    "geometry_class": cls,
                    "from": ids[p],
                    "to": ids[q],
                    "waypoints": line.tolist(),
                    "length": length,
                }
            )
        )
    return PathsFile(paths=records)
