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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine
from planner.model import Mission
from planner.paths.cost import PathCost
from planner.paths.metaheuristics import optimise
from planner.scenarios import generate
from planner.settings import PathSettings
from planner.world import World

OUT = Path("docs/bench")


@dataclass
class _Runs:
    """Per sampled pair: the run's seconds and candidate evaluations, and one population evaluation's seconds."""

    seconds: list[float] = field(default_factory=list)
    evaluations: list[int] = field(default_factory=list)
    per_eval: list[float] = field(default_factory=list)
    feasible: int = 0


def _time_pairs(mission: Mission, world: World, settings: PathSettings, classes: list[tuple[float, float]],
                pairs: int, seed: int) -> _Runs:
    """One metaheuristic run per random ordered pair (geometry classes in turn), timed."""
    pos = np.array(mission.node_positions())
    rng = np.random.default_rng(seed)
    runs = _Runs()
    for k in range(pairs):
        i, j = (int(v) for v in rng.choice(len(pos), 2, replace=False))
        margin, ceiling = classes[k % len(classes)]
        cost = PathCost(world, pos[i], pos[j], margin + settings.extra_clearance, ceiling, mission.bounds,
                        settings.weights, settings.waypoints, settings.risk_distance)
        t0 = time.perf_counter()
        res = optimise(settings.algorithm, cost, settings.population, settings.iterations,
                       np.random.default_rng([seed, k]), None, scale=settings.de_scale,
                       crossover=settings.de_crossover, de_fraction=settings.de_fraction)
        runs.seconds.append(time.perf_counter() - t0)
        runs.evaluations.append(res.evaluations)
        runs.feasible += int(res.best_cost < cost.penalty_base)
        # the same process's baseline: one vectorised evaluation of a population (the unit of work)
        pop = cost.lower + np.random.default_rng(k).random((settings.population, cost.dim)) * (cost.upper - cost.lower)
        t0 = time.perf_counter()
        cost.evaluate(pop)
        runs.per_eval.append(time.perf_counter() - t0)
    return runs


def _markdown(result: dict[str, Any]) -> str:
    r = result
    per_pair, total, pairs, population = (r["seconds_per_pair_mean"], r["estimated_total_core_seconds"],
                                          r["pairs_sampled"], r["population"])
    return "\n".join([
        "# The paper's approach: one 50 x 50 DE + E-WOA run per pair",
        "",
        f"Command: `{r['command']}`  ",
        f"Machine: {r['machine']}  ",
        f"Date: {r['date']}",
        "",
        f"{pairs} random ordered pairs of {r['preset']} (seed {r['seed']}), random initialisation, "
        f"population {population}, {r['iterations']} iterations, one process:",
        "",
        "| seconds per pair (mean +- std) | median | runs ending feasible | ordered pairs | geometry classes "
        "| estimated total |",
        "|---|---|---|---|---|---|",
        f"| {per_pair:.2f} +- {r['seconds_per_pair_std']:.2f} | {r['seconds_per_pair_median']:.2f} | "
        f"{100 * r['feasible_share']:.0f} % | {r['ordered_pairs']:,} | {r['geometry_classes']} | "
        f"{total / 3600:.1f} core-hours ({total / 3600 / 2:.1f} h on 2 cores) |",
        "",
        "The estimate is seconds per pair x ordered pairs x geometry classes (the metaheuristic is run once per "
        "class, the time per UAV then comes from the motion model). The machine is shared, so as a same-process "
        f"baseline: one evaluation of {population} candidates takes "
        f"{1000 * r['seconds_per_population_evaluation_median']:.1f} ms (median) and a run uses "
        f"{r['evaluations_per_pair_mean']:.0f} candidate evaluations, i.e. "
        f"{r['evaluations_per_pair_mean'] / population:.0f} population evaluations.",
        "",
    ])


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
    n = len(mission.node_positions())
    classes = sorted({(mission.safety_margin, mission.ceiling_of(u)) for u in mission.fleet})
    runs = _time_pairs(mission, world, settings, classes, args.pairs, args.seed)
    per_pair = float(np.mean(runs.seconds))
    ordered = n * (n - 1)
    result = {
        "command": ".venv/bin/python -m bench.paper_pair_time" + "".join(f" {a}" for a in (argv or sys.argv[1:])),
        "machine": machine(), "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "preset": args.preset, "seed": args.seed, "pairs_sampled": args.pairs,
        "population": settings.population, "iterations": settings.iterations,
        "seconds_per_pair_mean": per_pair, "seconds_per_pair_median": float(np.median(runs.seconds)),
        "seconds_per_pair_std": float(np.std(runs.seconds)), "feasible_share": runs.feasible / args.pairs,
        "ordered_pairs": ordered, "geometry_classes": len(classes),
        "estimated_total_core_seconds": per_pair * ordered * len(classes), "world_build_seconds": t_world,
        "evaluations_per_pair_mean": float(np.mean(runs.evaluations)),
        "seconds_per_population_evaluation_median": float(np.median(runs.per_eval)),
    }
    text = _markdown(result)
    args.out.mkdir(parents=True, exist_ok=True)
    name = "paper_pair_time" + ("_quick" if args.quick else "")
    (args.out / f"{name}.json").write_text(json.dumps(result, indent=1))
    (args.out / f"{name}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
