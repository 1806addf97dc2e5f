"""Stage 2's memory on a preset's real nodes and fleet, without stage 1: the hand-off representation alone.

Travel times come from a straight-line model per UAV kind (horizontal distance at max speed plus the
climb or descent at its rate), so the run needs no paths and finishes on a loaded machine; what it
measures is the part of the pipeline's peak that issue 17 is about: the stage-1 -> stage-2
hand-off (the instance's ``cost``) and stage 2's arrays. ``--layout per-uav`` rebuilds the old
hand-off (M nested lists of Python floats, as ``build_pairwise_paths`` made before issue 17),
``--layout shared`` the new one (``SharedTravelTimes``, one matrix per kind). Run each in a fresh
process; reported: peak RSS before and after building the instance (and stage 2's arrays) and after
solving; with ``--trace``, tracemalloc's top entries once the instance and arrays are built.

    .venv/bin/python -m bench.stage2_memory paper-480-48 --layout per-uav --trace
    .venv/bin/python -m bench.stage2_memory paper-480-48 --layout shared --trace
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
import tracemalloc
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.model import FleetInstance, Mission


def _hwm_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _straight_times(mission: Mission, pos: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Straight-line travel times (K, N+1, N+1), one matrix per kind of UAV, and each UAV's kind."""
    from planner.paths.matrix import motion_key

    keys = [motion_key(u) for u in mission.fleet]
    kinds = list(dict.fromkeys(keys))
    kind = np.array([kinds.index(k) for k in keys], dtype=np.intp)
    first = [keys.index(k) for k in kinds]
    horiz = np.linalg.norm(pos[None, :, :2] - pos[:, None, :2], axis=2)
    dz = pos[None, :, 2] - pos[:, None, 2]
    times = np.stack([
        horiz / u.max_speed + np.where(dz > 0, dz / u.max_climb_rate, -dz / u.max_descent_rate)
        for u in (mission.fleet[f] for f in first)
    ])
    return times, kind


def _instance(
    mission: Mission, pos: NDArray[np.float64], times: NDArray[np.float64], kind: NDArray[np.intp], layout: str
) -> FleetInstance:
    """Stage 2's instance with its cost as one dense matrix per UAV (nested lists, before issue 17) or shared."""
    from planner.model import FleetInstance
    from planner.paths.travel import SharedTravelTimes

    if layout == "per-uav":  # what build_pairwise_paths handed stage 2 before issue 17
        dense = times[kind]
        cost: Any = dense.tolist()
        del dense
    else:
        cost = cast(Any, SharedTravelTimes(times, kind))
    return FleetInstance.model_construct(
        n_tasks=len(mission.tasks), n_uavs=len(mission.fleet), beta=mission.objective.beta,
        service_time=[0.0, *(t.service_time for t in mission.tasks)], budget=[u.endurance for u in mission.fleet],
        cost=cost, nodes=mission.node_ids(), uavs=[u.id for u in mission.fleet],
        positions=[tuple(p) for p in pos.tolist()], reasons=None,
    )


def _print_trace() -> None:
    """What tracemalloc holds now, the top 8 lines, and stop tracing."""
    cur, _ = tracemalloc.get_traced_memory()
    print(f"tracemalloc: {cur / 2**20:.0f} MB traced with the instance and stage 2's arrays built; top 8:")
    for stat in tracemalloc.take_snapshot().statistics("lineno")[:8]:
        frame = stat.traceback[0]
        print(f"  {stat.size / 2**20:8.1f} MB  {stat.count:>9} blocks  {frame.filename.split('/work/')[-1]}:"
              f"{frame.lineno}", flush=True)
    tracemalloc.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("preset")
    ap.add_argument("--layout", choices=("per-uav", "shared"), required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--trace", action="store_true")
    args = ap.parse_args(argv)

    from planner.fleet import solve_routes
    from planner.fleet.search import default_time_limit
    from planner.pipeline import STAGE2_SHARE
    from planner.scenarios import generate

    mission = generate(args.preset, args.seed)
    pos = np.asarray(mission.node_positions(), dtype=np.float64)
    n = len(pos)
    times, kind = _straight_times(mission, pos)
    base = _hwm_mb()
    if args.trace:
        tracemalloc.start(4)
    t0 = time.perf_counter()
    instance = _instance(mission, pos, times, kind, args.layout)
    from planner.fleet.instance import to_arrays

    fa = to_arrays(instance)  # stage 2's arrays, as solve_routes builds them first
    if args.trace:  # the search itself is traced far too slowly; the memory is in the arrays
        _print_trace()
    del fa
    built = _hwm_mb()
    t1 = time.perf_counter()
    routes = solve_routes(instance, "default", seed=args.seed,
                          time_limit=STAGE2_SHARE * default_time_limit(instance.n_tasks))
    t2 = time.perf_counter()
    out = {"preset": args.preset, "layout": args.layout, "n_nodes": n, "n_uavs": len(mission.fleet),
           "kinds": len(times), "peak_rss_mb_before_instance": round(base, 1),
           "peak_rss_mb_after_instance": round(built, 1), "peak_rss_mb_after_stage2": round(_hwm_mb(), 1),
           "build_s": round(t1 - t0, 2), "stage2_s": round(t2 - t1, 2), "F": routes.objective.F}
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
