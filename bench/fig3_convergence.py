"""Reproduce the paper's Fig. 3: convergence of DE + E-WOA, WOA, PSO, DE, SOS and GWO at 50 x 50.

Every algorithm minimises the same cost of eq. 8 (planner.paths.cost.PathCost) from the same random
initial population (the paper's setting: no roadmap seeding) on blocked pairs, i.e. pairs of task
nodes whose straight segment fails certification, drawn from several scenario worlds. Writes
docs/bench/fig3_convergence.{md,json,png}: the mean best cost per iteration, the final cost
mean +- std, the share of runs ending feasible, the mean ratio to the best cost any algorithm found
on the pair, and the time per run. The DE + E-WOA run time per pair is the cost of the paper's
approach (one 50 x 50 run per pair), reported as seconds per pair.

    .venv/bin/python -m bench.fig3_convergence            # 3 worlds x 8 pairs, ~ 5 min on 2 cores
    .venv/bin/python -m bench.fig3_convergence --quick    # 3 worlds x 2 pairs, 20 x 20
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine
from planner.model import Mission
from planner.paths.cost import PathCost
from planner.paths.metaheuristics import OptimiseResult, optimise
from planner.scenarios import generate
from planner.settings import PathSettings
from planner.world import World
from planner.world.certify import certify

ORDER = ["de_ewoa", "woa", "pso", "de", "sos", "gwo"]
LABEL = {"de_ewoa": "DE + E-WOA", "woa": "WOA", "pso": "PSO", "de": "DE", "sos": "SOS", "gwo": "GWO"}
WORLDS = ["paper-60-6:1", "paper-120-12:2", "paper-240-24:3"]
OUT = Path("docs/bench")


@dataclass(frozen=True)
class Pair:
    world: str
    start: int
    goal: int
    distance: float


def blocked_pairs(mission: Mission, world: World, count: int, rng: np.random.Generator) -> list[Pair]:
    """``count`` random ordered task pairs whose straight segment fails certification."""
    pos = np.array(mission.node_positions())
    n = len(pos)
    ceiling = mission.bounds.max[2]
    out: list[Pair] = []
    tried: set[tuple[int, int]] = set()
    while len(out) < count and len(tried) < n * (n - 1):
        i, j = (int(v) for v in rng.choice(np.arange(1, n), 2, replace=False))
        if (i, j) in tried:
            continue
        tried.add((i, j))
        if not certify(world, pos[[i, j]], mission.safety_margin, ceiling).ok:
            out.append(Pair(mission.name, i, j, float(np.linalg.norm(pos[j] - pos[i]))))
    return out


def pair_cost(mission: Mission, world: World, pair: Pair, settings: PathSettings, relative: bool = True) -> PathCost:
    pos = np.array(mission.node_positions())
    return PathCost(
        world,
        pos[pair.start],
        pos[pair.goal],
        mission.safety_margin,
        mission.bounds.max[2],
        mission.bounds,
        settings.weights,
        settings.waypoints,
        settings.risk_distance,
        relative=relative,
    )


def params_of(name: str, settings: PathSettings) -> dict[str, float]:
    """The product's settings for its engine (DE + E-WOA); the others keep their textbook defaults."""
    if name == "de_ewoa":
        return {"scale": settings.de_scale, "crossover": settings.de_crossover, "de_fraction": settings.de_fraction}
    return {}


def run(
    worlds: list[str],
    per_world: int,
    population: int,
    iterations: int,
    seed: int,
    algorithms: list[str],
    settings: PathSettings,
    overrides: dict[str, dict[str, float]] | None = None,
    relative: bool = True,
    equal_evaluations: bool = False,
) -> dict[str, Any]:
    """Every algorithm on every pair; raw per-run records (plus SOS at the hybrid's evaluations)."""
    records: list[dict[str, Any]] = []
    equal: list[dict[str, Any]] = []
    pairs: list[Pair] = []
    for w_idx, spec in enumerate(worlds):
        preset, s = spec.split(":")
        mission = generate(preset, int(s))
        world = World.from_mission(mission)
        chosen = blocked_pairs(mission, world, per_world, np.random.default_rng([seed, w_idx]))
        for p_idx, pair in enumerate(chosen):
            pairs.append(pair)
            cost = pair_cost(mission, world, pair, settings, relative)
            for name in algorithms:
                params = {**params_of(name, settings), **(overrides or {}).get(name, {})}
                rng = np.random.default_rng([seed, w_idx, p_idx])  # same initial population for all
                record, res = _one_run(name, cost, mission, world, population, iterations, rng, params)
                records.append({"algorithm": name, "pair": len(pairs) - 1, **record})
                if name == "de_ewoa" and equal_evaluations:
                    # SOS spends 4 P evaluations per iteration: give it the hybrid's evaluations instead
                    its = max(1, round((res.evaluations - population) / (4 * population)))
                    sos = optimise("sos", cost, population, its, np.random.default_rng([seed, w_idx, p_idx]))
                    equal.append({"pair": len(pairs) - 1, "iterations": its, "final": sos.best_cost,
                                  "evaluations": sos.evaluations, "hybrid_evaluations": res.evaluations})
    return {"pairs": [p.__dict__ for p in pairs], "records": records, "sos_equal_evaluations": equal}


def _one_run(
    name: str, cost: PathCost, mission: Mission, world: World, population: int, iterations: int,
    rng: np.random.Generator, params: dict[str, float],
) -> tuple[dict[str, Any], OptimiseResult]:
    """One algorithm's run on one pair, and its record (history, final cost, certified or not, time, length)."""
    t0 = time.perf_counter()
    res = optimise(name, cost, population, iterations, rng, None, **params)
    elapsed = time.perf_counter() - t0
    line = cost.decode(res.best_x)
    ok = (
        bool(res.best_cost < cost.penalty_base)
        and certify(world, line, mission.safety_margin, mission.bounds.max[2]).ok
    )
    record = {
        "history": res.history.tolist(),
        "final": res.best_cost,
        "feasible": ok,
        "seconds": elapsed,
        "evaluations": res.evaluations,
        "length": float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()),
    }
    return record, res


def summarise(raw: dict[str, Any], algorithms: list[str]) -> dict[str, dict[str, Any]]:
    recs = raw["records"]
    n_pairs = len(raw["pairs"])
    best = np.full(n_pairs, np.inf)
    for r in recs:
        best[r["pair"]] = min(best[r["pair"]], r["final"])
    out: dict[str, dict[str, Any]] = {}
    for name in algorithms:
        mine = sorted((r for r in recs if r["algorithm"] == name), key=lambda r: r["pair"])
        final = np.array([r["final"] for r in mine])
        hist = np.array([r["history"] for r in mine])
        ratio = final / best[[r["pair"] for r in mine]]
        out[name] = {
            "final_mean": float(final.mean()),
            "final_std": float(final.std()),
            "final_median": float(np.median(final)),
            "ratio_to_best_mean": float(ratio.mean()),
            "wins": int(np.sum(final <= best[[r["pair"] for r in mine]])),
            "feasible": float(np.mean([r["feasible"] for r in mine])),
            "seconds_mean": float(np.mean([r["seconds"] for r in mine])),
            "seconds_median": float(np.median([r["seconds"] for r in mine])),
            "evaluations_mean": float(np.mean([r["evaluations"] for r in mine])),
            "curve": hist.mean(axis=0).tolist(),
            "ratio_curve": (hist / best[[r["pair"] for r in mine], None]).mean(axis=0).tolist(),
        }
    return out


def plot(summary: dict[str, dict[str, Any]], algorithms: list[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for name in algorithms:
        it = np.arange(1, len(summary[name]["curve"]) + 1)
        axes[0].plot(it, summary[name]["curve"], label=LABEL[name], lw=2 if name == "de_ewoa" else 1.2)
        axes[1].plot(it, summary[name]["ratio_curve"], label=LABEL[name], lw=2 if name == "de_ewoa" else 1.2)
    axes[0].set_yscale("log")
    axes[0].set_title("mean best cost J (eq. 8), penalties included")
    axes[1].set_yscale("log")
    axes[1].set_title("mean of best cost / best final cost on the pair")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(summary: dict[str, dict[str, Any]], algorithms: list[str], meta: dict[str, Any]) -> str:
    rows = _final_cost_table(summary, algorithms, meta)
    lowest = min(algorithms, key=lambda a: summary[a]["final_mean"])
    paper = summary.get("de_ewoa")
    lines = [
        "# Fig. 3: convergence of the six metaheuristics on the cost of eq. 8",
        "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}  ",
        f"Date: {meta['date']}  ",
        f"Setting: population {meta['population']}, {meta['iterations']} iterations, "
        f"{meta['waypoints']} waypoints, random initialisation (the paper's), the same initial population "
        f"for every algorithm on a pair; {meta['n_pairs']} blocked task pairs (straight segment fails "
        f"certification, drawn with seed {meta['seed']}) over the worlds {', '.join(meta['worlds'])}; "
        f"elapsed {meta['elapsed']:.0f} s.",
        "",
        *rows,
        "",
        f"Lowest final mean cost: **{LABEL[lowest]}**"
        + (" (DE + E-WOA ends lowest)." if lowest == "de_ewoa" else " (DE + E-WOA does NOT end lowest)."),
        "",
        "Costs include the infeasibility penalty (a floor above any feasible cost plus the violation), so a run "
        "that ends infeasible dominates a mean; the ratio column (final / best final of any algorithm on that "
        "pair) compares pairs of different length fairly. SOS spends 4 evaluations per member per iteration "
        "(its three phases), DE + E-WOA about 1.8 (quasi-oppositional learning every E-WOA iteration and "
        "diversification on stagnation), the others 1.",
        "",
        "![convergence](fig3_convergence.png)",
        "",
    ]
    return "\n".join([*lines, *_paper_sections(paper, meta)])


def _final_cost_table(summary: dict[str, dict[str, Any]], algorithms: list[str], meta: dict[str, Any]) -> list[str]:
    """Every algorithm's final cost, lowest mean first."""
    rows = [
        "| algorithm | final cost mean +- std | median | mean ratio to best on pair | best on pair | "
        "feasible | s / run (mean) | evaluations / run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in sorted(algorithms, key=lambda a: summary[a]["final_mean"]):
        s = summary[name]
        rows.append(
            f"| {LABEL[name]} | {s['final_mean']:.1f} +- {s['final_std']:.1f} | {s['final_median']:.1f} | "
            f"{s['ratio_to_best_mean']:.3f} | {s['wins']}/{meta['n_pairs']} | {100 * s['feasible']:.0f} % | "
            f"{s['seconds_mean']:.2f} | {s['evaluations_mean']:.0f} |"
        )
    return rows


def _paper_sections(paper: dict[str, Any] | None, meta: dict[str, Any]) -> list[str]:
    """SOS at the hybrid's evaluations, and the paper's approach's time per pair (where they ran)."""
    lines: list[str] = []
    equal = meta.get("sos_equal")
    if equal:
        lines += [
            "## SOS at the hybrid's number of evaluations",
            "",
            f"Per pair, SOS run for as many iterations as fit in the evaluations DE + E-WOA used there "
            f"(mean {equal['iterations']:.1f} iterations, {equal['evaluations']:.0f} evaluations against "
            f"the hybrid's {equal['hybrid_evaluations']:.0f}): final cost {equal['final_mean']:.1f} +- "
            f"{equal['final_std']:.1f}, against DE + E-WOA's {paper['final_mean'] if paper else float('nan'):.1f}.",
            "",
        ]
    if paper is not None:
        lines += [
            "## The paper's approach: one 50 x 50 DE + E-WOA run per pair",
            "",
            f"Random initialisation, one run per pair: mean {paper['seconds_mean']:.2f} s, median "
            f"{paper['seconds_median']:.2f} s per pair on one core ({meta['n_pairs']} pairs). "
            f"At that rate the 57,840 ordered pairs of paper-240-24 take about "
            f"{57840 * paper['seconds_mean'] / 3600:.1f} core-hours per geometry class "
            f"({57840 * paper['seconds_mean'] / 3600 / 2:.1f} h on this machine's 2 cores).",
            "",
        ]
    return lines


def _sos_equal(eq: list[dict[str, Any]]) -> dict[str, float] | None:
    """The means of SOS's runs at the hybrid's evaluations (None: not run)."""
    if not eq:
        return None
    return {
        "iterations": float(np.mean([e["iterations"] for e in eq])),
        "evaluations": float(np.mean([e["evaluations"] for e in eq])),
        "hybrid_evaluations": float(np.mean([e["hybrid_evaluations"] for e in eq])),
        "final_mean": float(np.mean([e["final"] for e in eq])),
        "final_std": float(np.std([e["final"] for e in eq])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 pairs per world, 20 x 20")
    ap.add_argument("--worlds", nargs="+", default=WORLDS, help="preset:seed scenario worlds")
    ap.add_argument("--pairs-per-world", type=int, default=8)
    ap.add_argument("--population", type=int, default=50)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs_per_world, args.population, args.iterations = 2, 20, 20
    settings = PathSettings()
    t0 = time.perf_counter()
    raw = run(args.worlds, args.pairs_per_world, args.population, args.iterations, args.seed, ORDER, settings,
              equal_evaluations=True)
    summary = summarise(raw, ORDER)
    meta = {
        "command": ".venv/bin/python -m bench.fig3_convergence"
        + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip(),
        "machine": machine(),
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "population": args.population,
        "iterations": args.iterations,
        "waypoints": settings.waypoints,
        "worlds": args.worlds,
        "n_pairs": len(raw["pairs"]),
        "elapsed": time.perf_counter() - t0,
        "seed": args.seed,
        "sos_equal": _sos_equal(raw["sos_equal_evaluations"]),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    name = "fig3_convergence" if not args.quick else "fig3_convergence_quick"
    if args.seed != 1:
        name += f"_seed{args.seed}"
    (args.out / f"{name}.json").write_text(json.dumps({"meta": meta, "summary": summary, **raw}, indent=1))
    title = f"{meta['n_pairs']} blocked pairs, {args.population} x {args.iterations}"
    plot(summary, ORDER, args.out / f"{name}.png", title)
    text = markdown(summary, ORDER, meta).replace("fig3_convergence.png", f"{name}.png")
    (args.out / f"{name}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
