"""Stage 1 build time on the paper's presets, cold (empty path DB) and warm, with the split; certification.

For each preset: ``build_pairwise_paths`` with the default process pool (one worker per core) and an
on-disk SQLite path database in a fresh temporary directory (cold), then again over the same
database (warm). The split: roadmap (corner roadmap + all-pairs Dijkstra + attachments), search
(line of sight + seed extraction), refinement and certification (CPU seconds summed over workers),
the parallel section's wall time, travel times (eq. 9) and DB reads/writes. Then every distinct path
of every matrix is certified again (``World.certify_many``) and the rate reported.

The paper's approach, one 50 x 50 DE + E-WOA run per pair, is timed on a sample of blocked pairs and
extrapolated: per UAV and ordered pair as the paper states it, and per geometry class and unordered
pair as this product shares geometry; the ratio to the cold build is reported.

    .venv/bin/python -m bench.stage1_build [--quick]

Writes docs/bench/stage1_build.{md,json}.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine
from gcs.pathdb import SqlitePathStore
from planner.context import PlanContext
from planner.model import Mission
from planner.parallel import ProcessPool
from planner.paths.cost import PathCost
from planner.paths.matrix import build_pairwise_paths, geometry_classes
from planner.paths.metaheuristics import optimise
from planner.paths.types import PairwisePaths
from planner.scenarios import generate
from planner.settings import PathSettings
from planner.world import World
from planner.world.certify import certify_many

OUT = Path(__file__).resolve().parent.parent / "docs" / "bench"
PRESETS = ["paper-60-6", "paper-120-12", "paper-240-24"]
TARGET_COLD, TARGET_WARM = 60.0, 2.0  # seconds, paper-240-24
SPLIT = [
    "roadmap",
    "search",
    "refinement",
    "metaheuristic",
    "certification",
    "travel_time_workers",
    "parallel_wall",
    "travel_time",
    "store_read",
    "store_write",
]


def build(preset: str, seed: int) -> dict[str, Any]:
    mission = generate(preset, seed)
    with tempfile.TemporaryDirectory(prefix="pathdb-") as tmp:
        store = SqlitePathStore(tmp)
        t = time.perf_counter()
        cpu = time.process_time()
        cold = build_pairwise_paths(mission, PathSettings(), context=PlanContext(store=store, executor=ProcessPool(0)))
        t_cold = time.perf_counter() - t
        main_cpu = time.process_time() - cpu
        t = time.perf_counter()
        warm_context = PlanContext(store=SqlitePathStore(tmp), executor=ProcessPool(0))
        warm = build_pairwise_paths(mission, PathSettings(), context=warm_context)
        t_warm = time.perf_counter() - t
        same = warm.instance.cost == cold.instance.cost
        stored = len(store)
    n_classes, n_ok, n_all, t_cert = _recertified(mission, cold)
    n = len(mission.tasks) + 1
    straight = sum(1 for (c, i, j), p in cold.paths.items() if i < j and len(p) == 2)
    return {
        "preset": preset,
        "seed": seed,
        "nodes": n,
        "uavs": len(mission.fleet),
        "ordered_pairs": n * (n - 1),
        "geometry_classes": n_classes,
        "distinct_paths": n_all,
        "straight_paths": straight,
        "forbidden_ordered": len(cold.reasons),
        "cold_seconds": t_cold,
        "main_cpu": main_cpu,
        "worker_cpu": cold.timings.get("worker_cpu", 0.0),
        "warm_seconds": t_warm,
        "warm_identical": same,
        "stored_rows": stored,
        "split": {k: cold.timings.get(k, 0.0) for k in SPLIT},
        "warm_split": {k: warm.timings.get(k, 0.0) for k in SPLIT},
        "certified": n_ok,
        "certify_seconds": t_cert,
        "mission": mission,
        "pairwise": cold,
    }


def _recertified(mission: Mission, cold: PairwisePaths) -> tuple[int, int, int, float]:
    """Every distinct path certified again on a fresh world: geometry classes, paths passing, paths, seconds."""
    world = World.from_mission(mission)
    classes = {c.name: c for c in geometry_classes(mission)}
    t = time.perf_counter()
    n_ok = n_all = 0
    for name, gc in classes.items():
        lines = [p for (c, i, j), p in cold.paths.items() if c == name and i < j]
        certs = certify_many(world, lines, gc.margin, gc.ceiling, exact=False)
        n_ok += sum(c.ok for c in certs)
        n_all += len(certs)
    return len(classes), n_ok, n_all, time.perf_counter() - t


def paper_sample(mission_result: dict[str, Any], pairs: int, seed: int) -> dict[str, Any]:
    """Seconds per pair of the paper's engine: one random-init 50 x 50 DE + E-WOA run on eq. 8."""
    mission = mission_result["mission"]
    cold = mission_result["pairwise"]
    world = World.from_mission(mission)
    s = PathSettings()
    gc = geometry_classes(mission)[0]
    blocked = [(i, j) for (c, i, j), p in cold.paths.items() if c == gc.name and i < j and len(p) > 2]
    rng = np.random.default_rng(seed)
    pick = [blocked[k] for k in rng.choice(len(blocked), size=min(pairs, len(blocked)), replace=False)]
    pts = np.array(mission.node_positions())
    seconds: list[float] = []
    feasible = 0
    for i, j in pick:
        cost = PathCost(
            world,
            pts[i],
            pts[j],
            gc.margin + s.extra_clearance,
            gc.ceiling,
            mission.bounds,
            s.weights,
            s.waypoints,
            s.risk_distance,
        )
        t = time.perf_counter()
        res = optimise("de_ewoa", cost, s.population, s.iterations, rng)
        seconds.append(time.perf_counter() - t)
        feasible += cost.is_feasible(res.best_x)
    per_pair = float(np.mean(seconds))
    n = mission_result["nodes"]
    m = mission_result["uavs"]
    per_uav_ordered = per_pair * m * n * (n - 1)  # the paper: every UAV, every ordered pair
    per_class_unordered = per_pair * mission_result["geometry_classes"] * n * (n - 1) / 2
    return {
        "sample_pairs": len(pick),
        "seconds_per_pair": per_pair,
        "feasible": feasible,
        "paper_as_stated_seconds": per_uav_ordered,
        "shared_geometry_seconds": per_class_unordered,
        "ratio_as_stated": per_uav_ordered / mission_result["cold_seconds"],
        "ratio_shared": per_class_unordered / mission_result["cold_seconds"],
    }


def markdown(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    return "\n".join([*_times_table(rows, meta), *_paths_table(rows), *_cpu_table(rows), *_targets(rows),
                      *_paper_table(rows)]) + "\n"


def _times_table(rows: list[dict[str, Any]], meta: dict[str, Any]) -> list[str]:
    """The header and the build times with their split."""
    out = [
        "# Stage 1: matrix build time",
        "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}  ",
        f"Date: {meta['date']}  ",
        f"Load average at start: {meta['load']} (the machine is shared; every figure is wall-clock under it)",
        "",
        "Cold = empty on-disk path DB; warm = the same DB again. Split in seconds (refinement, certification",
        "and eq. 9 in workers are seconds summed over the pool's workers; parallel wall is their wall time;",
        "the rest runs in the main process).",
        "",
        "| preset | ordered pairs | UAVs | cold s | warm s | roadmap | search | refinement | certification "
        "| eq. 9 in workers | parallel wall | eq. 9 + matrices (main) | DB read | DB write |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        s = r["split"]
        out.append(
            f"| {r['preset']} | {r['ordered_pairs']} | {r['uavs']} | {r['cold_seconds']:.1f} | {r['warm_seconds']:.2f} "
            f"| {s['roadmap']:.2f} | {s['search']:.2f} | {s['refinement']:.1f} | {s['certification']:.1f} "
            f"| {s['travel_time_workers']:.1f} | {s['parallel_wall']:.1f} | {s['travel_time']:.2f} "
            f"| {s['store_read']:.2f} | {s['store_write']:.2f} |"
        )
    return out


def _paths_table(rows: list[dict[str, Any]]) -> list[str]:
    """How many distinct paths, straight and certified, and whether warm gave the cold result."""
    out = [
        "",
        "| preset | distinct paths (class x unordered pair) | straight | certified | rate | forbidden (ordered) "
        "| warm = cold |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        rate = 100.0 * r["certified"] / max(r["distinct_paths"], 1)
        out.append(
            f"| {r['preset']} | {r['distinct_paths']} | {r['straight_paths']} | {r['certified']} | {rate:.2f} % "
            f"| {r['forbidden_ordered']} | {r['warm_identical']} |"
        )
    return out


def _cpu_table(rows: list[dict[str, Any]]) -> list[str]:
    """CPU seconds of the cold build, main process and workers."""
    out = [
        "",
        "CPU seconds of the cold build, to separate the method's cost from the machine's load: main process",
        "(serial) and pool workers (parallel); on an otherwise idle 2-core machine the wall time would be",
        "about main + workers / 2.",
        "",
        "| preset | main CPU s | workers CPU s | main + workers / 2 | measured wall s |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        out.append(
            f"| {r['preset']} | {r['main_cpu']:.1f} | {r['worker_cpu']:.1f} "
            f"| {r['main_cpu'] + r['worker_cpu'] / 2:.1f} | {r['cold_seconds']:.1f} |"
        )
    return out


def _targets(rows: list[dict[str, Any]]) -> list[str]:
    """The verdict on the targets (paper-240-24), when that preset ran."""
    big = next((r for r in rows if r["preset"] == "paper-240-24"), None)
    if big is None:
        return []
    return [
        "",
        f"Targets (paper-240-24): cold <= {TARGET_COLD:.0f} s: **{big['cold_seconds']:.1f} s "
        f"({'met' if big['cold_seconds'] <= TARGET_COLD else 'NOT met'})**; warm <= {TARGET_WARM:.0f} s: "
        f"**{big['warm_seconds']:.2f} s ({'met' if big['warm_seconds'] <= TARGET_WARM else 'NOT met'})**.",
    ]


def _paper_table(rows: list[dict[str, Any]]) -> list[str]:
    """The paper's approach timed on a sample of pairs."""
    out = [
        "",
        "The paper's approach (one random-init 50 x 50 DE + E-WOA run per pair), timed on a sample:",
        "",
        "| preset | sample | s / pair | feasible | as stated (per UAV, ordered) | shared geometry (per class, "
        "unordered) | ratio to cold build |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        p = r.get("paper")
        if p:
            out.append(
                f"| {r['preset']} | {p['sample_pairs']} | {p['seconds_per_pair']:.2f} | {p['feasible']} "
                f"| {p['paper_as_stated_seconds'] / 3600:.1f} h | {p['shared_geometry_seconds'] / 3600:.1f} h "
                f"| {p['ratio_as_stated']:.0f}x / {p['ratio_shared']:.0f}x |"
            )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="paper-60-6 only, 2 sampled pairs for the paper's engine")
    ap.add_argument("--presets", nargs="+", default=PRESETS)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--paper-pairs", type=int, default=6, help="pairs sampled for the paper's engine per preset")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.presets, args.paper_pairs = ["paper-60-6"], 2
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"
    rows = []
    for preset in args.presets:
        r = build(preset, args.seed)
        r["paper"] = paper_sample(r, args.paper_pairs, args.seed) if args.paper_pairs > 0 else None
        print(
            f"{preset}: cold {r['cold_seconds']:.1f} s, warm {r['warm_seconds']:.2f} s, certified "
            f"{r['certified']}/{r['distinct_paths']}",
            flush=True,
        )
        rows.append(r)
    meta = {
        "command": ".venv/bin/python -m bench.stage1_build"
        + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip(),
        "machine": machine(),
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "load": load,
    }
    for r in rows:
        r.pop("mission")
        r.pop("pairwise")
    args.out.mkdir(parents=True, exist_ok=True)
    name = "stage1_build" if not args.quick else "stage1_build_quick"
    (args.out / f"{name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    text = markdown(rows, meta)
    (args.out / f"{name}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
