"""Stage 3 deconfliction on the paper presets: separation reached and what it cost in makespan.

Stage 1 (default engine) and stage 2 build each preset's routes; stage 3 smooths and time-scales
them and staggers departures from the shared depot until every pair of airborne UAVs keeps
``min_separation`` (15 m by default). Reported: the closest sampled approach, an independent check
of it on trajectories resampled every 0.05 s, the guaranteed bound at every instant, the makespan
before and after staggering (target increase <= 5 %), the largest delay, holds and the stage's run
time. A second table shows a congested depot (``congested_depot``: eight UAVs with short routes
around one depot, ten random layouts) with staggering alone against the plan that may add holds.

    .venv/bin/python -m bench.deconfliction [--quick] [--presets ...] [--seed N] [--cache DIR]

``--cache`` shares bench.table2_smoothing's cache of stage 1-2 results (same default-engine routes).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine
from planner.smoothing import smooth_routes
from planner.smoothing.trajectory import TimedRoute
from planner.world.world import World

OUT = Path("docs/bench")


def independent_separation(routes: list[TimedRoute | None], dt_check: float = 0.05) -> float:
    """Closest approach of airborne UAVs on a fresh 0.05 s grid (numpy over time, all pairs)."""
    live = [r for r in routes if r is not None]
    end = max(r.end for r in live)
    t = np.arange(0.0, end, dt_check)
    pos = np.full((len(t), len(live), 3), np.nan)
    for j, r in enumerate(live):
        on = r.airborne(t)
        pos[on, j] = r.state(t[on])[0]
    iu, ju = np.triu_indices(len(live), 1)
    best = math.inf
    for a in range(0, len(t), 2048):
        d = np.linalg.norm(pos[a : a + 2048, iu] - pos[a : a + 2048, ju], axis=2)
        if np.any(np.isfinite(d)):
            best = min(best, float(np.nanmin(d)))
    return best


def congested_depot(m: int = 8, seed: int = 4) -> list[TimedRoute | None]:
    """``m`` UAVs, each with one or two 5 s tasks within 150 m of one depot, in open air (straight raw
    legs), smoothed and time-scaled: a depot where take-offs, landings and routes keep meeting."""
    import itertools

    from planner.model import FleetInstance, Mission
    from planner.paths.travel import FleetProblem
    from planner.paths.types import PairwisePaths
    from planner.settings import SmoothingSettings
    from planner.smoothing.stage import smooth_uav

    rng = np.random.default_rng(seed)
    tasks = []
    for k in range(2 * m):
        ang, r = rng.uniform(0, 2 * math.pi), rng.uniform(40, 150)
        tasks.append({"id": f"t{k}", "position": [200 + r * math.cos(ang), 200 + r * math.sin(ang), 30],
                      "service_time": 5.0})
    mission = Mission.model_validate({
        "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
        "bounds": {"min": [0, 0, 0], "max": [400, 400, 150]}, "safety_margin": 5.0,
        "depot": {"position": [200, 200, 0]}, "tasks": tasks, "obstacles": [],
        "fleet": [{"id": f"u{k}", "max_speed": 10, "max_accel": 3, "max_climb_rate": 3, "max_descent_rate": 2,
                   "max_curvature": 0.1, "endurance": 2000} for k in range(m)]})
    world = World.from_mission(mission)
    nodes = np.asarray(mission.node_positions())
    n = len(nodes)
    paths = {("c0", p, q): np.array([nodes[p], nodes[q]]) for p, q in itertools.permutations(range(n), 2)}
    cost = [[[float(np.linalg.norm(nodes[p] - nodes[q])) / 10 for q in range(n)] for p in range(n)]
            for _ in range(m)]
    inst = FleetInstance(n_tasks=n - 1, n_uavs=m, service_time=[0.0] + [5.0] * (n - 1), budget=[2000.0] * m,
                         cost=cost)
    pw = PairwisePaths(problem=FleetProblem.from_instance(inst), geometry_class=["c0"] * m, paths=paths)
    routes = [[0, 2 * u + 1, 2 * u + 2, 0] if rng.random() < 0.6 else [0, 2 * u + 1, 0] for u in range(m)]
    return [smooth_uav(mission, world, pw, u, routes[u], SmoothingSettings())[1] for u in range(m)]


def congested(seed: int) -> dict[str, Any]:
    """Staggering alone, with holds, and the chosen plan (holds and other placement orders) on one
    congested-depot layout."""
    from planner.smoothing.deconflict import deconflict

    timed = congested_depot(8, seed)
    speeds, endurance = [10.0] * len(timed), [2000.0] * len(timed)
    stagger = deconflict(timed, speeds, 15.0, 0.1, holds=False, orders=1)
    held = deconflict(timed, speeds, 15.0, 0.1, endurance=endurance, orders=1)
    t0 = time.perf_counter()
    best = deconflict(timed, speeds, 15.0, 0.1, endurance=endurance)
    elapsed = time.perf_counter() - t0
    return {"layout_seed": seed, "makespan_before_s": best.makespan_before,
            "stagger_increase_pct": 100.0 * stagger.makespan_increase,
            "holds_increase_pct": 100.0 * held.makespan_increase,
            "chosen_increase_pct": 100.0 * best.makespan_increase,
            "holds_s": sum(map(sum, best.holds)),
            "independent_check_m": independent_separation([best.apply(u, r) for u, r in enumerate(timed) if r]),
            "guaranteed_m": best.guaranteed_separation, "deconflict_s": elapsed}


def run(preset: str, seed: int, cache: Path | None = None) -> dict[str, Any]:
    from bench.table2_smoothing import cached_raw_routes

    t0 = time.perf_counter()
    mission, world, pairwise, routes, _ = cached_raw_routes(preset, seed, "roadmap", cache)
    t1 = time.perf_counter()
    res = smooth_routes(mission, world, pairwise, routes, mission.planner.smoothing)
    t2 = time.perf_counter()
    dec = res.deconfliction
    assert dec is not None
    flying = [t for t in res.uavs if t.legs]
    return {
        "preset": preset, "seed": seed, "uavs": len(mission.fleet), "flying": len(flying),
        "min_separation_setting_m": mission.planner.smoothing.min_separation,
        "min_separation_m": res.min_separation,
        "independent_check_m": independent_separation(res.timed),
        "guaranteed_m": dec.guaranteed_separation,
        "makespan_before_s": dec.makespan_before, "makespan_after_s": dec.makespan_after,
        "makespan_increase_pct": 100.0 * res.makespan_increase,
        "max_delay_s": max(dec.delays), "delayed_uavs": sum(d > 0 for d in dec.delays),
        "holds_s": sum(map(sum, dec.holds)),
        "stage12_s": t1 - t0, "stage3_s": t2 - t1,
        "over_budget": [mission.fleet[u].id for u in res.over_budget],
    }


def _presets_report(rows: list[dict[str, Any]], command: str, date: str) -> list[str]:
    """The header, each preset's separation and makespan, and the verdict on the targets."""
    md = ["# Stage 3: deconfliction", "", f"Command: `{command}`  ", f"Machine: {machine()}  ", f"Date: {date}", "",
          "| Preset | UAVs flying | Min separation (m) | Check at 0.05 s (m) | Guaranteed (m) | Makespan before (s) "
          "| after (s) | Increase | Max delay (s) | Holds (s) | Stage 3 (s) |", "|" + "---|" * 11]
    for r in rows:
        md.append(f"| {r['preset']} | {r['flying']} | {r['min_separation_m']:.1f} | {r['independent_check_m']:.1f} | "
                  f"{r['guaranteed_m']:.1f} | {r['makespan_before_s']:.1f} | {r['makespan_after_s']:.1f} | "
                  f"{r['makespan_increase_pct']:.2f} % | {r['max_delay_s']:.1f} | {r['holds_s']:.1f} | "
                  f"{r['stage3_s']:.1f} |")
    md += [""]
    for r in rows:
        ok_sep = r["independent_check_m"] >= r["min_separation_setting_m"]
        ok_ms = r["makespan_increase_pct"] <= 5.0
        md.append(f"- {r['preset']}: separation >= {r['min_separation_setting_m']} m {'met' if ok_sep else 'NOT met'}; "
                  f"makespan increase <= 5 % {'met' if ok_ms else 'NOT met'}")
    return md


def _congested_report(jam: list[dict[str, Any]]) -> list[str]:
    """The congested depot's layouts: makespan increase by staggering, holds and the kept plan."""
    md = ["", "Congested depot (`congested_depot`: 8 UAVs, one or two 5 s tasks each within 150 m of the depot, "
           "15 m separation, 0.1 s samples): makespan increase with staggered departures alone (longest route "
           "first), with holds allowed (longest first), and of the plan stage 3 keeps (staggering or holds, in "
           "the longest-first order or one of 7 seeded shuffles, the smallest makespan). Separation and time of "
           "the kept plan.", "",
           "| Layout | Makespan before (s) | Staggering alone | With holds | Kept plan | Its holds (s) "
           "| Check at 0.05 s (m) | Guaranteed (m) | Deconflict (s) |", "|" + "---|" * 9]
    for j in jam:
        md.append(f"| {j['layout_seed']} | {j['makespan_before_s']:.1f} | {j['stagger_increase_pct']:.1f} % | "
                  f"{j['holds_increase_pct']:.1f} % | {j['chosen_increase_pct']:.1f} % | {j['holds_s']:.1f} | "
                  f"{j['independent_check_m']:.1f} | {j['guaranteed_m']:.1f} | {j['deconflict_s']:.2f} |")
    mean = {k: sum(j[k] for j in jam) / len(jam) for k in ("stagger_increase_pct", "holds_increase_pct",
                                                           "chosen_increase_pct")}
    md += ["", f"Mean makespan increase: {mean['stagger_increase_pct']:.1f} % staggering alone, "
           f"{mean['holds_increase_pct']:.1f} % with holds (they win on "
           f"{sum(j['holds_increase_pct'] < j['stagger_increase_pct'] - 1e-9 for j in jam)} of {len(jam)} layouts), "
           f"{mean['chosen_increase_pct']:.1f} % for the kept plan; the 5 % target is for the presets, a depot "
           "this congested queues its take-offs and landings whatever the plan."]
    return md


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="paper-60-6 only")
    ap.add_argument("--presets", nargs="*", default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=None, help="stage 1-2 cache shared with bench.table2_smoothing")
    args = ap.parse_args(argv)
    presets = args.presets or (["paper-60-6"] if args.quick else ["paper-60-6", "paper-120-12", "paper-240-24"])
    command = ("python -m bench.deconfliction " + " ".join(argv if argv is not None else sys.argv[1:])).strip()
    date = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    rows = []
    for preset in presets:
        rows.append(run(preset, args.seed, args.cache))
        print(json.dumps(rows[-1]), flush=True)
    md = _presets_report(rows, command, date)
    jam = [congested(k) for k in range(1, 4 if args.quick else 11)]
    md += _congested_report(jam)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "deconfliction.md").write_text("\n".join(md) + "\n")
    (OUT / "deconfliction.json").write_text(json.dumps({"command": command, "machine": machine(), "date": date,
                                                        "rows": rows, "congested": jam}, indent=2) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
