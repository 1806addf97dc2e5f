"""Whole-pipeline plan times per stage, peak memory, warm-database times and the scaling curve.

Each measurement runs ``gcs plan``'s library call in a fresh child process (so peak RSS is that
run's own) with a fresh path database unless it measures the warm case. Writes
docs/bench/pipeline.{md,json} and docs/bench/pipeline_scaling.png.

    .venv/bin/python -m bench.pipeline            # targets + scaling curve up to 960 tasks
    .venv/bin/python -m bench.pipeline --quick    # targets at 60 and 240 tasks only
    .venv/bin/python -m bench.pipeline --preset paper-1000-100 --warm   # one preset, cold then warm
    .venv/bin/python -m bench.pipeline --preset paper-1000-100 --warm --db /tmp/db   # keep the database ...
    .venv/bin/python -m bench.pipeline --preset paper-1000-100 --warm-only --db /tmp/db   # ... warm again

Peak RSS is reported per stage (the main process's high-water mark when the stage ended, from
/proc/self/status) and for the stage-1 workers (the largest child's ``ru_maxrss``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import multiprocessing as mp
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from planner.context import PlanContext

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "bench"

TARGETS = {  # seconds, from issue 8
    "paper-60-6": {"total": 10.0},
    "paper-240-24": {"total": 90.0, "stage1": 60.0, "stage2": 3.5, "stage3": 20.0},
}
BIG_TARGETS = {  # issue 17: seconds and MB (peak RSS, main + workers)
    "paper-1000-100": {"cold": 60.0, "warm": 10.0, "rss": 2048.0},
    "paper-2000-200": {"cold": 300.0, "rss": 4096.0},
}
WARM_TARGET = ("paper-240-24", 15.0)


REFERENCE_SECONDS = 60.0  # issue 17: stage 2's F within 2 % of the default given 60 s
REFERENCE_GAP = 0.02


def _reference(mission: Any, db: str) -> dict[str, Any]:
    """Stage 2 as the pipeline runs it against the default given ``REFERENCE_SECONDS``, same problem.

    The problem is stage 1's, read back from the path database the plan has just filled (a warm
    build: the same FleetProblem the plan solved first); both solves run in this process, one after
    the other, so the ratio is taken in the same minutes.
    """
    from gcs.pathdb import open_path_store
    from planner.fleet import solve_routes
    from planner.fleet.search import default_time_limit
    from planner.paths.matrix import build_pairwise_paths
    from planner.pipeline import STAGE2_SHARE

    s = mission.planner
    context = PlanContext(store=open_path_store(Path(db)))
    problem = build_pairwise_paths(mission, s.paths, context=context, seed=s.seed).problem
    fast_limit = s.fleet.time_limit or STAGE2_SHARE * default_time_limit(problem.n_tasks)
    out: dict[str, Any] = {}
    for name, limit in (("fast", fast_limit), ("reference", REFERENCE_SECONDS)):
        t = time.perf_counter()
        routes = solve_routes(problem, s.fleet.method, s.fleet, seed=s.seed, time_limit=limit)
        out[name] = {"time_limit": limit, "wall": time.perf_counter() - t, "F": routes.objective.F,
                     "unassigned": len(routes.unassigned)}
    out["ratio"] = out["fast"]["F"] / out["reference"]["F"]
    return out


def _plan_checks(mission: Any, plan: Any) -> dict[str, Any]:
    """The plan checks of issue 17: every raw leg certified, flown geometry outside the margin, budgets
    (endurance), separation; counts of what fails (0 everywhere is a pass)."""
    import numpy as np

    from planner.world import World
    from planner.world.certify import certify_many

    world = World.from_mission(mission)
    ceiling = {u.id: mission.ceiling_of(u) for u in mission.fleet}
    uncertified = 0
    for up in plan.uavs:
        lines = [np.asarray(leg.raw_path, dtype=np.float64) for leg in up.legs]
        certs = certify_many(world, lines, mission.safety_margin, ceiling[up.uav]) if lines else []
        uncertified += sum(not c.ok for c in certs)
    legs = [leg for up in plan.uavs for leg in up.legs]
    out = {
        "legs": len(legs),
        "uncertified_legs": uncertified,
        "legs_inside_margin": sum(leg.min_clearance < mission.safety_margin - 1e-6 for leg in legs),
        "over_budget": sum(up.over_budget for up in plan.uavs),
        "separation_ok": plan.min_separation is None
        or plan.min_separation >= mission.planner.smoothing.min_separation - 1e-6,
    }
    out["passed"] = not (out["uncertified_legs"] or out["legs_inside_margin"] or out["over_budget"]) and bool(
        out["separation_ok"]
    )
    return out


def _child(preset: str, seed: int, db: str, dask: bool, queue: Any, reference: bool = False) -> None:
    from gcs.pathdb import open_path_store
    from planner.parallel import make_executor
    from planner.pipeline import plan_mission
    from planner.scenarios import generate

    mission = generate(preset, seed)
    cluster, address = _local_cluster() if dask else (None, None)
    stage_peak: dict[str, float] = {}
    current = ["start"]

    def progress(stage: str, done: int, total: int) -> None:
        name = stage.split(".")[0]
        if name != current[0]:
            stage_peak[current[0]] = _hwm_mb()
            current[0] = name

    started = time.perf_counter()
    context = PlanContext(store=open_path_store(Path(db)), executor=make_executor(0, address))
    plan = plan_mission(mission, None, progress, context)
    wall = time.perf_counter() - started
    stage_peak[current[0]] = _hwm_mb()
    if cluster is not None:
        cluster.close()
    self_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    extra: dict[str, Any] = {"plan_checks": _plan_checks(mission, plan)}
    if reference:
        extra["stage2_reference"] = _reference(mission, db)
    queue.put(
        {
            **extra,
            "preset": preset,
            "wall": wall,
            "timings": plan.timings,
            "peak_rss_mb": round(self_rss, 1),
            "peak_worker_rss_mb": round(child_rss, 1),
            "peak_rss_mb_at_end_of": {k: round(v, 1) for k, v in stage_peak.items()},
            "F": plan.objective.F,
            "makespan": plan.objective.makespan,
            "min_separation": plan.min_separation,
            "unassigned": len(plan.unassigned),
        }
    )


def _local_cluster() -> tuple[Any, str]:
    """A two-worker dask cluster on this machine (one process each) and its scheduler's address."""
    from distributed import LocalCluster

    cluster = LocalCluster(  # type: ignore[no-untyped-call]  # distributed ships no annotations here
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return cluster, cluster.scheduler_address


def _hwm_mb() -> float:
    """This process's peak RSS so far, MB (VmHWM)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(preset: str, db: Path, seed: int = 1, dask: bool = False, reference: bool = False) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(preset, seed, str(db), dask, queue, reference))
    proc.start()
    result: dict[str, Any] = queue.get(timeout=3600)
    proc.join()
    result["dask"] = dask
    return result


def _fit_exponent(ns: list[int], ts: list[float]) -> float:
    import numpy as np

    ok = [(n, t) for n, t in zip(ns, ts, strict=True) if t > 0]
    if len(ok) < 2:
        return math.nan
    x, y = np.log([n for n, _ in ok]), np.log([t for _, t in ok])
    return float(np.polyfit(x, y, 1)[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--preset", action="append", help="only these presets, one fresh process each (repeatable)")
    ap.add_argument("--warm", action="store_true", help="with --preset: a warm run after each cold one")
    ap.add_argument(
        "--reference",
        action="store_true",
        help=f"with --preset: after the cold plan, stage 2 again as the pipeline runs it and with "
        f"{REFERENCE_SECONDS:g} s, on the same problem, and the F ratio",
    )
    ap.add_argument("--db", type=Path, help="with --preset: keep the path databases in DB/PRESET (default: temporary)")
    ap.add_argument("--warm-only", action="store_true", help="with --preset --db: a warm run on the kept database")
    args = ap.parse_args(argv)
    if args.preset:
        cases = ("warm",) if args.warm_only else ("cold", "warm") if args.warm else ("cold",)
        return run_presets(args.preset, cases, args.reference, args.db)
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in TARGETS:
            db = Path(tmp) / preset
            cold = measure(preset, db)
            cold["case"] = "cold"
            runs.append(cold)
            print(json.dumps(cold), flush=True)
            if preset == WARM_TARGET[0]:
                warm = measure(preset, db)
                warm["case"] = "warm"
                runs.append(warm)
                print(json.dumps(warm), flush=True)
        scaling: list[dict[str, Any]] = []
        sizes = [60, 120, 240] if args.quick else [60, 120, 240, 480, 960]
        for n in sizes:
            r = measure(f"paper-{n}-{n // 10}", Path(tmp) / f"s{n}")
            r["n"] = n
            scaling.append(r)
            print(json.dumps(r), flush=True)
        dask_runs: list[dict[str, Any]] = []
        if not args.quick:
            for dask in (False, True):
                r = measure("paper-240-24", Path(tmp) / f"d{int(dask)}", dask=dask)
                dask_runs.append(r)
                print(json.dumps(r), flush=True)
    write_report(runs, scaling, dask_runs, " ".join(["python -m bench.pipeline", *(argv or sys.argv[1:])]))
    return 0


def run_presets(
    presets: list[str], cases: tuple[str, ...], reference: bool = False, keep: Path | None = None
) -> int:
    """The given runs ("cold", "warm") of the given presets, one fresh process each; JSON lines and a table.
    The path databases live in ``keep`` (``keep/PRESET``) when given, else in a temporary directory."""
    import os

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in presets:
            db = (keep or Path(tmp)) / preset
            if "cold" in cases and db.exists():
                raise SystemExit(f"{db} exists: a cold run needs a new path database")
            for case in cases:
                r = measure(preset, db, reference=reference and case == "cold")
                r["case"] = case
                r["load_average"] = os.getloadavg()
                rows.append(r)
                print(json.dumps(r), flush=True)
    _print_table(rows)
    return 0


def _print_table(rows: list[dict[str, Any]]) -> None:
    """The runs as a markdown table with each preset's targets met / NOT met, then stage 2 against its reference."""
    print("\n| mission | case | stage 1 s | stage 2 s | stage 3 s | total s | peak RSS MB main (end of stage 1 / 2 / 3)"
          " / workers | F | load avg 1 min | targets |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        t, at = r["timings"], r["peak_rss_mb_at_end_of"]
        want = BIG_TARGETS.get(r["preset"], {})
        verdict = []
        if r["case"] in want:
            ok = t["total"] <= want[r["case"]]
            verdict.append(f"{r['case']} <= {want[r['case']]:g} s: {'met' if ok else 'NOT met'}")
        if "rss" in want:
            rss = r["peak_rss_mb"] + r["peak_worker_rss_mb"]
            verdict.append(f"RSS <= {want['rss']:g} MB: {'met' if rss <= want['rss'] else 'NOT met'}")
        print(
            f"| {r['preset']} | {r['case']} | {t.get('stage1', 0):.2f} | {t.get('stage2', 0):.2f} | "
            f"{t.get('stage3', 0):.2f} | {t.get('total', 0):.2f} | {at.get('stage1', 0):.0f} / "
            f"{at.get('stage2', 0):.0f} / {at.get('stage3', 0):.0f} / {r['peak_worker_rss_mb']:.0f} | {r['F']:.1f} | "
            f"{r['load_average'][0]:.2f} | {'; '.join(verdict)} |"
        )
        print(f"  plan checks ({r['preset']}, {r['case']}): {json.dumps(r['plan_checks'])}")
    for r in rows:
        if "stage2_reference" in r:
            ref = r["stage2_reference"]
            gap = ref["ratio"] - 1.0
            print(
                f"\n{r['preset']}: stage 2 F {ref['fast']['F']:.1f} ({ref['fast']['time_limit']:g} s limit, "
                f"{ref['fast']['wall']:.1f} s wall) against {ref['reference']['F']:.1f} "
                f"({REFERENCE_SECONDS:g} s limit, {ref['reference']['wall']:.1f} s wall): {100 * gap:+.2f} % "
                f"(target <= {100 * REFERENCE_GAP:g} %: {'met' if gap <= REFERENCE_GAP else 'NOT met'})"
            )


def write_report(
    runs: list[dict[str, Any]], scaling: list[dict[str, Any]], dask_runs: list[dict[str, Any]], command: str
) -> None:
    from bench.common import machine

    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "pipeline.json").write_text(json.dumps({"runs": runs, "scaling": scaling, "dask": dask_runs}, indent=1))
    lines = [
        "# Whole pipeline",
        "",
        f"`{command}` on {dt.date.today().isoformat()}, {machine()}. Each row is one fresh process; "
        "'cold' starts from an empty path database, 'warm' reuses the one the cold run filled.",
        "",
        "| mission | case | stage 1 s | stage 2 s | stage 3 s | total s | peak RSS MB (main / workers) "
        "| target | met |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        t = r["timings"]
        target = TARGETS[r["preset"]] if r["case"] == "cold" else {"total": WARM_TARGET[1]}
        met = all(t.get(k, math.inf) <= v for k, v in target.items())
        want = ", ".join(f"{k} <= {v:g}" for k, v in target.items())
        lines.append(
            f"| {r['preset']} | {r['case']} | {t.get('stage1', 0):.2f} | {t.get('stage2', 0):.2f} | "
            f"{t.get('stage3', 0):.2f} | {t.get('total', 0):.2f} | {r['peak_rss_mb']} / {r['peak_worker_rss_mb']} | "
            f"{want} | {'yes' if met else 'NO'} |"
        )
    if scaling:
        ns = [r["n"] for r in scaling]
        lines += ["", "## Scaling (M = N / 10, cold database)", ""]
        lines += ["| N | stage 1 s | stage 2 s | stage 3 s | total s | peak RSS MB |", "|---|---|---|---|---|---|"]
        for r in scaling:
            t = r["timings"]
            lines.append(
                f"| {r['n']} | {t.get('stage1', 0):.2f} | {t.get('stage2', 0):.2f} | {t.get('stage3', 0):.2f} | "
                f"{t.get('total', 0):.2f} | {r['peak_rss_mb']} |"
            )
        exps = {k: _fit_exponent(ns, [r["timings"].get(k, 0) for r in scaling]) for k in ("stage1", "stage2", "stage3")}
        lines += ["", "Fitted growth exponent (time ~ N^k): " + ", ".join(f"{k} {v:.2f}" for k, v in exps.items()), ""]
        lines.append("![scaling](pipeline_scaling.png)")
        _plot(scaling)
    if dask_runs:
        lines += ["", "## Stage 1 on a Dask LocalCluster (2 workers) against the process pool, paper-240-24", ""]
        lines += ["| executor | stage 1 s |", "|---|---|"]
        for r in dask_runs:
            lines.append(f"| {'Dask LocalCluster' if r['dask'] else 'process pool'} | {r['timings']['stage1']:.2f} |")
    (OUT / "pipeline.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _plot(scaling: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    ns = [r["n"] for r in scaling]
    for k in ("stage1", "stage2", "stage3", "total"):
        ax.loglog(ns, [max(r["timings"].get(k, 0), 1e-3) for r in scaling], "o-", label=k)
    ax.set_xlabel("tasks N (M = N/10)")
    ax.set_ylabel("seconds")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    bx.plot(ns, [r["peak_rss_mb"] for r in scaling], "o-", label="main process")
    bx.plot(ns, [r["peak_worker_rss_mb"] for r in scaling], "s-", label="largest worker")
    bx.set_xlabel("tasks N")
    bx.set_ylabel("peak RSS, MB")
    bx.legend()
    fig.tight_layout()
    fig.savefig(OUT / "pipeline_scaling.png", dpi=100)


if __name__ == "__main__":
    sys.exit(main())
