"""Time of the paper's stage-1 approach: one 50 x 50 DE + E-WOA run per ordered pair, random init.

Samples ordered node pairs of a scenario (any pair, with or without line of sight, as the paper
plans every pair), runs the hybrid once per pair on the cost of eq. 8 in this one process, and
extrapolates to all ordered pairs and geometry classes of the mission. The roadmap engine's build
time divided by this estimate is the speed-up the matrix builder reports.

    .venv/bin/python -m bench.paper_pair_time            # 24 pairs of paper-240-24
    .venv/bin/python -m bench.paper_pair_time --quick    # 6 pairs
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import machine
from planner.paths.cost import PathCost
from planner.paths.metaheuristics import optimise
from planner.scenarios import generate
from planner.settings import PathSettings
from planner.world import World

OUT = Path("docs/bench")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="6 pairs")
    ap.add_argument("--preset", default="paper-240-24")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pairs", type=int, default=24)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs = 6
    mission = generate(args.preset, args.seed)
    settings = PathSettings()
    t_world = time.perf_counter()
    world = World.from_mission(mission)
    t_world = time.perf_counter() - t_world
    pos = np.array(mission.node_positions())
    n = len(pos)
    classes = sorted({(mission.safety_margin, mission.ceiling_of(u)) for u in mission.fleet})
    rng = np.random.default_rng(args.seed)
    seconds: list[float] = []
    evaluations: list[int] = []
    per_eval: list[float] = []
    feasible = 0
    for k in range(args.pairs):
        i, j = (int(v) for v in rng.choice(n, 2, replace=False))
        margin, ceiling = classes[k % len(classes)]
        cost = PathCost(world, pos[i], pos[j], margin + settings.extra_clearance, ceiling, mission.bounds,
                        settings.weights, settings.waypoints, settings.risk_distance)
        t0 = time.perf_counter()
        res = optimise(settings.algorithm, cost, settings.population, settings.iterations,
                       np.random.default_rng([args.seed, k]), None, scale=settings.de_scale,
                       crossover=settings.de_crossover, de_fraction=settings.de_fraction)
        seconds.append(time.perf_counter() - t0)
        evaluations.append(res.evaluations)
        feasible += int(res.best_cost < cost.penalty_base)
        # the same process's baseline: one vectorised evaluation of a population (the unit of work)
        pop = cost.lower + np.random.default_rng(k).random((settings.population, cost.dim)) * (cost.upper - cost.lower)
        t0 = time.perf_counter()
        cost.evaluate(pop)
        per_eval.append(time.perf_counter() - t0)
    per_pair = float(np.mean(seconds))
    ordered = n * (n - 1)
    total = per_pair * ordered * len(classes)
    result = {
        "command": ".venv/bin/python -m bench.paper_pair_time" + "".join(f" {a}" for a in (argv or sys.argv[1:])),
        "machine": machine(), "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "preset": args.preset, "seed": args.seed, "pairs_sampled": args.pairs,
        "population": settings.population, "iterations": settings.iterations,
        "seconds_per_pair_mean": per_pair, "seconds_per_pair_median": float(np.median(seconds)),
        "seconds_per_pair_std": float(np.std(seconds)), "feasible_share": feasible / args.pairs,
        "ordered_pairs": ordered, "geometry_classes": len(classes),
        "estimated_total_core_seconds": total, "world_build_seconds": t_world,
        "evaluations_per_pair_mean": float(np.mean(evaluations)),
        "seconds_per_population_evaluation_median": float(np.median(per_eval)),
    }
    text = "\n".join([
        "# The paper's approach: one 50 x 50 DE + E-WOA run per pair",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}  ",
        f"Date: {result['date']}",
        "",
        f"{args.pairs} random ordered pairs of {args.preset} (seed {args.seed}), random initialisation, "
        f"population {settings.population}, {settings.iterations} iterations, one process:",
        "",
        "| seconds per pair (mean +- std) | median | runs ending feasible | ordered pairs | geometry classes "
        "| estimated total |",
        "|---|---|---|---|---|---|",
        f"| {per_pair:.2f} +- {result['seconds_per_pair_std']:.2f} | {result['seconds_per_pair_median']:.2f} | "
        f"{100 * feasible / args.pairs:.0f} % | {ordered:,} | {len(classes)} | {total / 3600:.1f} core-hours "
        f"({total / 3600 / 2:.1f} h on 2 cores) |",
        "",
        "The estimate is seconds per pair x ordered pairs x geometry classes (the metaheuristic is run once per "
        "class, the time per UAV then comes from the motion model). The machine is shared, so as a same-process "
        f"baseline: one evaluation of {settings.population} candidates takes "
        f"{1000 * result['seconds_per_population_evaluation_median']:.1f} ms (median) and a run uses "
        f"{result['evaluations_per_pair_mean']:.0f} candidate evaluations, i.e. "
        f"{result['evaluations_per_pair_mean'] / settings.population:.0f} population evaluations.",
        "",
    ])
    args.out.mkdir(parents=True, exist_ok=True)
    name = "paper_pair_time" + ("_quick" if args.quick else "")
    (args.out / f"{name}.json").write_text(json.dumps(result, indent=1))
    (args.out / f"{name}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
