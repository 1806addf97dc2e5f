"""Stage 3 alone, repeatably: CPU seconds of ``smooth_routes`` on one preset's stage-1 and stage-2 result.

Stages 1 and 2 run once (stage 1 through a path database in ``--work``) and their result is kept in
``--work`` as a pickle, so stage 3 can be timed again and again on the same routes, alternating
builds (run a base tree with ``PYTHONPATH=<base tree>``: with ``--workers 1`` the script calls
``smooth_routes`` as every build does). CPU seconds are this process's plus its workers'
(``RUSAGE_CHILDREN``), which a shared machine's load does not inflate as it does wall time.

    .venv/bin/python -m bench.scale_stage3 paper-480-48 --workers 2 --rounds 2
"""

from __future__ import annotations

import argparse
import json
import pickle
import resource
import sys
import time
from pathlib import Path
from typing import Any


def _stages_1_and_2(preset: str, work: Path) -> tuple[Any, Any, Any]:
    """The preset's mission, stage 1's PairwisePaths and stage 2's Routes (cached in ``work``)."""
    from planner.scenarios import generate

    mission = generate(preset, 1)
    cache = work / f"{preset}.pkl"
    if cache.exists():
        pairwise, routes = pickle.loads(cache.read_bytes())
        return mission, pairwise, routes
    from gcs.pathdb import open_path_store
    from planner.context import PlanContext
    from planner.fleet import solve_routes
    from planner.fleet.search import default_time_limit
    from planner.parallel import make_executor
    from planner.paths.matrix import build_pairwise_paths
    from planner.pipeline import STAGE2_SHARE

    s = mission.planner
    context = PlanContext(store=open_path_store(work / f"{preset}.db"), executor=make_executor(0))
    pairwise = build_pairwise_paths(mission, s.paths, context=context, seed=s.seed)
    limit = STAGE2_SHARE * default_time_limit(pairwise.problem.n_tasks)
    routes = solve_routes(pairwise.problem, s.fleet.method, s.fleet, seed=s.seed, time_limit=limit)
    cache.write_bytes(pickle.dumps((pairwise, routes)))
    return mission, pairwise, routes


def _cpu() -> tuple[float, float]:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("preset")
    ap.add_argument("--workers", type=int, default=1, help="1: in this process; more: a process pool")
    ap.add_argument("--rounds", type=int, default=1, help="stage 3 this many times on one leg cache")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_scale_stage3"))
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    from planner.smoothing import smooth_routes
    from planner.world.world import World

    mission, pairwise, routes = _stages_1_and_2(args.preset, args.work)
    world = World.from_mission(mission)
    extra: dict[str, Any] = {}
    if args.workers != 1 or args.rounds > 1:
        from planner.parallel import make_executor
        from planner.smoothing.batch import LegCache

        extra = {"executor": make_executor(args.workers), "cache": LegCache()}
    for r in range(args.rounds):
        (me0, kids0), wall0 = _cpu(), time.perf_counter()
        result = smooth_routes(mission, world, pairwise, routes, mission.planner.smoothing, **extra)
        (me1, kids1), wall1 = _cpu(), time.perf_counter()
        print(json.dumps({
            "preset": args.preset, "workers": args.workers, "round": r + 1,
            "legs": sum(len(legs) for legs in result.legs), "cpu_main": round(me1 - me0, 2),
            "cpu_workers": round(kids1 - kids0, 2), "wall": round(wall1 - wall0, 2),
            "over_budget": result.over_budget, "min_separation": round(result.min_separation, 3),
            "makespan_increase": round(result.makespan_increase, 5),
            "durations": round(sum(t.timed.duration for t in result.uavs if t.timed is not None), 3),
        }), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
