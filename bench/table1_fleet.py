"""Paper Table 1: fleet planning methods on paper-60-6 / paper-120-12 / paper-240-24, with OR-Tools.

For every preset and seed, one fleet instance; on it, in the same run: the paper's four methods
(cost-greedy, greedy-balance, partition-only, paper-full), our ``default`` at its default time limit,
and OR-Tools' routing solver (``bench.ortools_fleet``: objective F, guided local search) at the same
time limit as ``default`` and at a long limit (30 s). Reported: makespan, total cost, F, imbalance CV
(mean +- std over seeds), median wall-clock and CPU runtime, and each method's F gap to the best F
any method found on that instance (mean over seeds). Then the issue's targets, each met or not.

Instances are stage 1's obstacle-aware matrices (``planner.paths.matrix.build_pairwise_paths``) when
``--source stage1`` (cached under ``--cache``, since stage 1 is slow and not what is measured here);
``--source synthetic`` uses ``bench.fleet_synthetic`` (straight-line, climb/descent-rate travel times
on the same scenario). The report says which source each figure used.

    .venv/bin/python -m bench.table1_fleet            # 5 seeds, 3 sizes, OR-Tools 30 s (~15 min)
    .venv/bin/python -m bench.table1_fleet --quick    # 2 seeds, 60 and 120 tasks, OR-Tools 10 s
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from bench.common import machine
from bench.fleet_synthetic import synthetic_preset
from bench.ortools_fleet import solve_ortools
from planner.fleet import solve_routes
from planner.fleet.search import default_time_limit
from planner.model import FleetInstance, Routes

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "bench" / "table1_fleet"
PRESETS = ["paper-60-6", "paper-120-12", "paper-240-24"]
PAPER_METHODS = ["cost-greedy", "greedy-balance", "partition-only", "paper-full"]
PAPER_FULL_RUNTIME = {"paper-60-6": 0.32, "paper-120-12": 0.93, "paper-240-24": 3.49}
PAPER_TABLE = {  # the paper's Table 1 F and makespan, for the side-by-side view
    "paper-60-6": {"partition-only": (12.95, 78.41), "paper-full": (12.59, 77.29)},
    "paper-120-12": {"partition-only": (12.84, 136.31), "paper-full": (12.41, 134.76)},
    "paper-240-24": {"partition-only": (11.76, 266.68), "paper-full": (11.51, 264.34)},
}


def stage1_instance(preset: str, seed: int, cache: Path) -> FleetInstance:
    """Stage 1's fleet instance of the scenario, built once and cached as JSON."""
    path = cache / f"{preset}-seed{seed}.json"
    if path.exists():
        return FleetInstance.model_validate_json(path.read_text())
    from planner.paths.matrix import build_pairwise_paths
    from planner.scenarios import generate

    mission = generate(preset, seed)
    instance = build_pairwise_paths(mission, mission.planner.paths).instance
    cache.mkdir(parents=True, exist_ok=True)
    path.write_text(instance.model_dump_json())
    return instance


def instance_for(preset: str, seed: int, source: str, cache: Path) -> tuple[FleetInstance, str]:
    if source == "synthetic":
        return synthetic_preset(preset, seed), "synthetic"
    return stage1_instance(preset, seed, cache), "stage1"


def _timed(fn: Any, *args: Any, **kwargs: Any) -> tuple[Routes, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    result: Routes = fn(*args, **kwargs)
    return result, time.perf_counter() - wall, time.process_time() - cpu


def run(presets: list[str], seeds: list[int], long_limit: float, source: str, cache: Path) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    for preset in presets:
        for seed in seeds:
            instance, used = instance_for(preset, seed, source, cache)
            limit = default_time_limit(instance.n_tasks)
            runs: dict[str, tuple[Routes, float, float]] = {}
            for method in [*PAPER_METHODS, "default"]:
                runs[method] = _timed(solve_routes, instance, method, seed=seed)
            runs[f"ortools-{limit:g}s"] = _timed(solve_ortools, instance, limit)
            runs[f"ortools-{long_limit:g}s"] = _timed(solve_ortools, instance, long_limit)
            best = min(r.objective.F for r, _, _ in runs.values())
            for method, (r, wall, cpu) in runs.items():
                o = r.objective
                rows.append(
                    {
                        "preset": preset,
                        "seed": seed,
                        "source": used,
                        "method": method.replace(f"-{limit:g}s", "-same").replace(f"-{long_limit:g}s", "-long"),
                        "time_limit": limit,
                        "F": o.F,
                        "makespan": o.makespan,
                        "total_cost": o.total_cost,
                        "imbalance_cv": o.imbalance_cv,
                        "unassigned": len(r.unassigned),
                        "wall_s": wall,
                        "cpu_s": cpu,
                        "gap": o.F / best - 1.0,
                    }
                )
            line = "  ".join(f"{m}={r.objective.F:.1f}" for m, (r, _, _) in runs.items())
            print(f"{preset} seed {seed} ({used}): {line}", flush=True)
    return {"rows": rows, "long_limit": long_limit}


def _ms(values: list[float], fmt: str = ".2f") -> str:
    if len(values) == 1:
        return format(values[0], fmt)
    return f"{format(statistics.mean(values), fmt)} ± {format(statistics.stdev(values), fmt)}"


def summarise(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for r in rows:
        out.setdefault((r["preset"], r["method"]), {"rows": []})["rows"].append(r)
    for cell in out.values():
        rs = cell["rows"]
        for k in ("F", "makespan", "total_cost", "imbalance_cv", "gap", "unassigned"):
            cell[k] = [r[k] for r in rs]
        cell["wall_median"] = statistics.median(r["wall_s"] for r in rs)
        cell["cpu_median"] = statistics.median(r["cpu_s"] for r in rs)
    return out


def targets(summary: dict[tuple[str, str], dict[str, Any]], presets: list[str]) -> list[tuple[str, bool, str]]:
    checks = []
    for p in presets:
        po, pf, de = summary[(p, "partition-only")], summary[(p, "paper-full")], summary[(p, "default")]
        orl = summary[(p, "ortools-long")]
        mk = statistics.mean(pf["makespan"]) < statistics.mean(po["makespan"])
        f = statistics.mean(pf["F"]) < statistics.mean(po["F"])
        d_mk = statistics.mean(pf["makespan"]) / statistics.mean(po["makespan"]) - 1
        d_f = statistics.mean(pf["F"]) / statistics.mean(po["F"]) - 1
        checks.append(
            (
                f"{p}: paper-full better than partition-only on makespan and F",
                mk and f,
                f"makespan {d_mk:+.1%}, F {d_f:+.1%} (paper: -2.1..-3.4 %, -0.9..-1.4 %)",
            )
        )
        limit = PAPER_FULL_RUNTIME[p]
        checks.append(
            (
                f"{p}: paper-full median runtime <= {limit} s (wall)",
                pf["wall_median"] <= limit,
                f"{pf['wall_median']:.3f} s wall, {pf['cpu_median']:.3f} s CPU",
            )
        )
        wins = sum(a <= b + 1e-9 for a, b in zip(de["F"], orl["F"], strict=True))
        mean_ok = statistics.mean(de["F"]) <= statistics.mean(orl["F"])
        tl = de["rows"][0]["time_limit"]
        checks.append(
            (
                f"{p}: default F <= OR-Tools-long F (mean over seeds)",
                mean_ok,
                f"{statistics.mean(de['F']):.1f} vs {statistics.mean(orl['F']):.1f}; "
                f"per seed {wins}/{len(de['F'])} at or below",
            )
        )
        checks.append(
            (
                f"{p}: default within its {tl:g} s limit (median CPU seconds)",
                de["cpu_median"] <= tl,
                f"{de['cpu_median']:.2f} s CPU, {de['wall_median']:.2f} s wall under the load above; "
                f"OR-Tools-long got {orl['cpu_median']:.1f} s CPU of its {orl['rows'][0]['wall_s']:.0f} s",
            )
        )
    return checks


_METHODS = [*PAPER_METHODS, "default", "ortools-same", "ortools-long"]


def markdown(result: dict[str, Any], meta: dict[str, Any]) -> str:
    rows = result["rows"]
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    summary = summarise(rows)
    lines = [*_method_table(result, meta, summary, presets), *_paper_full_table(summary, presets)]
    lines += ["", "Targets of issue 4:", "", "| target | met | figures |", "| --- | --- | --- |"]
    lines += [f"| {name} | {'yes' if ok else 'NO'} | {figures} |" for name, ok, figures in targets(summary, presets)]
    return "\n".join([*lines, *_per_instance_table(rows, presets)]) + "\n"


def _method_table(result: dict[str, Any], meta: dict[str, Any], summary: dict[tuple[str, str], Any],
                  presets: list[str]) -> list[str]:
    """The header and Table 1: every method's mean figures per instance."""
    rows = result["rows"]
    sources = sorted({r["source"] for r in rows})
    n_seeds = len({r["seed"] for r in rows})
    methods = _METHODS
    lines = [
        "# Stage 2: fleet planning (paper Table 1) with OR-Tools",
        "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}  ",
        f"Date: {meta['date']}  ",
        f"Load average at start: {meta['load']} (the machine is shared; wall-clock figures are under it)  ",
        f"Instances: {', '.join(sources)} matrices of `planner.scenarios.generate(preset, seed)`, "
        f"seeds {meta['seeds']}",
        "",
        f"Mean ± std over {n_seeds} seeds; runtime is the median (wall / CPU seconds). Gap: F over the best F "
        "any method found on the same instance, minus 1, averaged over seeds. OR-Tools-same runs for "
        f"default's time limit, OR-Tools-long for {result['long_limit']:g} s. Units are seconds (the "
        "paper's table has its own units, so compare ratios, not values).",
        "",
        "| instance (N, M) | method | makespan | total cost | F | imbalance CV | gap to best F | unassigned "
        "| runtime wall | runtime CPU |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for p in presets:
        for m in methods:
            c = summary.get((p, m))
            if c is None:
                continue
            label = m if m != "ortools-long" else f"ortools-{result['long_limit']:g}s"
            if m == "ortools-same":
                label = f"ortools-{c['rows'][0]['time_limit']:g}s"
            lines.append(
                f"| {p} | {label} | {_ms(c['makespan'])} | {_ms(c['total_cost'])} | {_ms(c['F'])} | "
                f"{_ms(c['imbalance_cv'], '.3f')} | {statistics.mean(c['gap']):+.2%} | {sum(c['unassigned'])} | "
                f"{c['wall_median']:.3f} | {c['cpu_median']:.3f} |"
            )
    return lines


def _paper_full_table(summary: dict[tuple[str, str], Any], presets: list[str]) -> list[str]:
    """Paper-full's change against partition-only, ours beside the paper's."""
    lines = [
        "",
        "Paper-full against partition-only (ours and the paper's):",
        "",
        "| instance | ours: makespan | ours: F | paper: makespan | paper: F |",
        "| --- | --- | --- | --- | --- |",
    ]
    for p in presets:
        po, pf = summary[(p, "partition-only")], summary[(p, "paper-full")]
        (pm0, pf0), (pm1, pf1) = PAPER_TABLE[p]["partition-only"], PAPER_TABLE[p]["paper-full"]
        lines.append(
            f"| {p} | {statistics.mean(pf['makespan']) / statistics.mean(po['makespan']) - 1:+.1%} | "
            f"{statistics.mean(pf['F']) / statistics.mean(po['F']) - 1:+.1%} | "
            f"{pm1 / pm0 - 1:+.1%} | {pf1 / pf0 - 1:+.1%} |"
        )
    return lines


def _per_instance_table(rows: list[dict[str, Any]], presets: list[str]) -> list[str]:
    """F of every method on every instance."""
    methods = _METHODS
    lines = [
        "",
        "Per instance F (every method):",
        "",
        "| instance | seed | " + " | ".join(methods) + " |",
        "| --- | --- | " + " | ".join("---" for _ in methods) + " |",
    ]
    for p in presets:
        for s in sorted({r["seed"] for r in rows if r["preset"] == p}):
            by = {r["method"]: r["F"] for r in rows if r["preset"] == p and r["seed"] == s}
            lines.append(f"| {p} | {s} | " + " | ".join(f"{by[m]:.1f}" for m in methods if m in by) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 seeds, 60 and 120 tasks, OR-Tools long = 10 s")
    ap.add_argument("--presets", nargs="+", default=None)
    ap.add_argument("--seeds", type=int, default=None, help="seeds 1..K (default 5, quick 2)")
    ap.add_argument("--ortools-long", type=float, default=None, help="long OR-Tools limit, s (default 30)")
    ap.add_argument("--source", choices=["synthetic", "stage1"], default="stage1")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/table1_fleet_instances"))
    ap.add_argument("--out", type=Path, default=None, help="report path without extension")
    args = ap.parse_args(argv)
    presets = args.presets or (PRESETS[:2] if args.quick else PRESETS)
    seeds = list(range(1, (args.seeds or (2 if args.quick else 5)) + 1))
    long_limit = args.ortools_long or (10.0 if args.quick else 30.0)
    out = args.out or (OUT.with_name("table1_fleet_quick") if args.quick else OUT)
    meta = {
        "command": "python -m bench.table1_fleet " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine(),
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "load": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "seeds": f"{seeds[0]}..{seeds[-1]}",
    }
    result = run(presets, seeds, long_limit, args.source, args.cache)
    text = markdown(result, meta)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, **result}, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
