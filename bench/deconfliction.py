"""Stage 3 deconfliction on the paper presets: separation reached and what it cost in makespan.

Stage 1 (default engine) and stage 2 build each preset's routes; stage 3 smooths and time-scales
them and staggers departures from the shared depot until every pair of airborne UAVs keeps
``min_separation`` (15 m by default). Reported: the closest sampled approach, an independent check
of it on trajectories resampled every 0.05 s, the guaranteed bound at every instant, the makespan
before and after staggering (target increase <= 5 %), the largest delay and the stage's run time.

    .venv/bin/python -m bench.deconfliction [--quick] [--presets ...] [--seed N]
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
from planner.fleet import solve_routes
from planner.scenarios import generate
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


def run(preset: str, seed: int) -> dict[str, Any]:
    from planner.paths.matrix import build_pairwise_paths

    mission = generate(preset, seed)
    t0 = time.perf_counter()
    pairwise = build_pairwise_paths(mission, mission.planner.paths)
    routes = solve_routes(pairwise.instance, "default", mission.planner.fleet, seed=seed)
    t1 = time.perf_counter()
    world = World.from_mission(mission)
    res = smooth_routes(mission, world, pairwise, routes, mission.planner.smoothing)
    t2 = time.perf_counter()
    dec = res.deconfliction
    assert dec is not None
    flying = [p for p in res.uav_plans if p.legs]
    return {
        "preset": preset, "seed": seed, "uavs": len(mission.fleet), "flying": len(flying),
        "min_separation_setting_m": mission.planner.smoothing.min_separation,
        "min_separation_m": res.min_separation,
        "independent_check_m": independent_separation(res.timed),
        "guaranteed_m": dec.guaranteed_separation,
        "makespan_before_s": dec.makespan_before, "makespan_after_s": dec.makespan_after,
        "makespan_increase_pct": 100.0 * res.makespan_increase,
        "max_delay_s": max(dec.delays), "delayed_uavs": sum(d > 0 for d in dec.delays),
        "stage12_s": t1 - t0, "stage3_s": t2 - t1,
        "over_budget": [p.uav for p in res.uav_plans if p.over_budget],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="paper-60-6 only")
    ap.add_argument("--presets", nargs="*", default=None)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    presets = args.presets or (["paper-60-6"] if args.quick else ["paper-60-6", "paper-120-12", "paper-240-24"])
    command = ("python -m bench.deconfliction " + " ".join(argv if argv is not None else sys.argv[1:])).strip()
    date = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    rows = []
    for preset in presets:
        rows.append(run(preset, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    md = ["# Stage 3: deconfliction", "", f"Command: `{command}`  ", f"Machine: {machine()}  ", f"Date: {date}", "",
          "| Preset | UAVs flying | Min separation (m) | Check at 0.05 s (m) | Guaranteed (m) | Makespan before (s) "
          "| after (s) | Increase | Max delay (s) | Stage 3 (s) |", "|" + "---|" * 10]
    for r in rows:
        md.append(f"| {r['preset']} | {r['flying']} | {r['min_separation_m']:.1f} | {r['independent_check_m']:.1f} | "
                  f"{r['guaranteed_m']:.1f} | {r['makespan_before_s']:.1f} | {r['makespan_after_s']:.1f} | "
                  f"{r['makespan_increase_pct']:.2f} % | {r['max_delay_s']:.1f} | {r['stage3_s']:.1f} |")
    md += [""]
    for r in rows:
        ok_sep = r["independent_check_m"] >= r["min_separation_setting_m"]
        ok_ms = r["makespan_increase_pct"] <= 5.0
        md.append(f"- {r['preset']}: separation >= {r['min_separation_setting_m']} m {'met' if ok_sep else 'NOT met'}; "
                  f"makespan increase <= 5 % {'met' if ok_ms else 'NOT met'}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "deconfliction.md").write_text("\n".join(md) + "\n")
    (OUT / "deconfliction.json").write_text(json.dumps({"command": command, "machine": machine(), "date": date,
                                                        "rows": rows}, indent=2) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
