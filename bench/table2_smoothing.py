"""Paper Table 2 on this planner: the four smoothing methods on the same raw routes.

For each preset and stage-1 engine (``paper``: the raw metaheuristic paths; ``roadmap``: the default
near-shortest paths), stage 1 builds the pairwise paths, stage 2 the routes, and every UAV's route
is smoothed leg by leg by each method (raw polyline, uniform, fixed-knot, adaptive-paper: the paper's
pure eq. 23-25, adaptive: the default, fitted to the string-pulled leg) and time-scaled.
Per method: mean route length, mean of the per-route max curvature (one estimator for all methods:
Menger curvature at 1 m spacing, see planner/smoothing/metrics.py), geometry compute time per route,
straightness (route length over the sum of straight node-to-node distances), min clearance, the share
of legs certified (checked again here on 20 000 points a leg), legs over the UAV's curvature limit
by eq. 25, fallbacks, and limit violations of the time-scaled trajectory found by finite differences
of samples every 0.05 s. Two bound rows: the taut strings of the raw legs at the margin (what smoothing
inside the raw corridor can reach) and, per leg, the shortest certified shape found by any means
(taut string, any method, the other engine's path of the same pair).

    .venv/bin/python -m bench.table2_smoothing [--quick] [--presets ...] [--engines paper roadmap] [--cache DIR]
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine
from planner.context import PlanContext
from planner.fleet import solve_routes
from planner.model import UAV, Mission, Routes
from planner.paths.types import PairwisePaths
from planner.scenarios import generate
from planner.settings import PlannerSettings
from planner.smoothing import METHODS
from planner.smoothing.metrics import estimated_max_curvature
from planner.smoothing.stage import smooth_uav
from planner.smoothing.trajectory import TimedRoute
from planner.smoothing.types import SmoothedLeg
from planner.world.world import World

OUT = Path("docs/bench")
CHECK_DT = 0.05
PAPER = {"length": -8.5, "curvature": -41.5}
PAPER_ROWS = {"raw": (2984.6, 0.65, 0.0, 1.107), "uniform": (2840.8, 0.56, 0.25, 1.053),
              "fixed-knot": (2803.2, 0.49, 0.31, 1.039), "adaptive": (2731.4, 0.38, 0.42, 1.013)}


def raw_routes(preset: str, seed: int, engine: str, base: tuple[Mission, PairwisePaths, Routes, dict[str, float]]
               | None = None) -> tuple[Mission, World, PairwisePaths, Routes, dict[str, float]]:
    """The raw routes every method smooths.

    Routes are stage 2's (default method) on the default engine's matrices. With ``engine='roadmap'``
    the legs' raw paths are those of that build; with ``engine='paper'`` each leg's raw path is the
    paper engine's path for that pair (stage 1 run on a mission of the leg's nodes only, with a
    path store shared across legs): a stage-1 path depends only on the world, the class, the settings
    and the endpoints, so it is the path a full paper-engine build would store, without planning the
    other ~N^2 / 2 pairs.
    """
    from planner.parallel import SerialExecutor
    from planner.paths.matrix import build_pairwise_paths
    from planner.paths.pathdb import MemoryPathStore

    if base is None:
        mission = generate(preset, seed)
        t0 = time.perf_counter()
        pairwise = build_pairwise_paths(mission, mission.planner.paths)
        t1 = time.perf_counter()
        routes = solve_routes(pairwise.problem, "default", mission.planner.fleet, seed=seed)
        t2 = time.perf_counter()
        stage_t = {"stage1_roadmap_s": t1 - t0, "stage2_s": t2 - t1}
    else:
        mission, pairwise, routes, stage_t = base
        t2 = time.perf_counter()
    settings = mission.planner.model_copy(deep=True)
    if engine == "paper":
        paper = settings.paths.model_copy(update={"engine": "paper"})
        store = MemoryPathStore()
        paths = {}
        for u, route in enumerate(routes.routes):
            cls = pairwise.geometry_class[u]
            for p, q in itertools.pairwise(route):
                if p == q or (cls, p, q) in paths:
                    continue
                nodes = [i for i in (p, q) if i != 0]
                sub = mission.model_copy(update={"tasks": [mission.tasks[i - 1] for i in nodes]})
                built = build_pairwise_paths(sub, paper, context=PlanContext(store=store, executor=SerialExecutor()))
                local = {0: 0, **{i: k + 1 for k, i in enumerate(nodes)}}
                sub_cls = built.geometry_class[u]
                paths[(cls, p, q)] = built.paths[(sub_cls, local[p], local[q])]
        pairwise = PairwisePaths(pairwise.problem, pairwise.geometry_class, paths)
    t3 = time.perf_counter()
    return mission, World.from_mission(mission), pairwise, routes, {**stage_t, "stage1_paper_legs_s": t3 - t2}


def cached_raw_routes(preset: str, seed: int, engine: str, cache: Path | None
                      ) -> tuple[Mission, World, PairwisePaths, Routes, dict[str, float]]:
    """``raw_routes``, kept in ``cache`` (a directory) between runs when one is given."""
    import pickle

    if cache is None:
        return raw_routes(preset, seed, engine)
    path = cache / f"table2-{preset}-{engine}-{seed}.pkl"
    if path.exists():
        mission, pairwise, routes, stage_t = pickle.loads(path.read_bytes())
        return mission, World.from_mission(mission), pairwise, routes, stage_t
    base = cache / f"table2-{preset}-roadmap-{seed}.pkl"
    if engine != "roadmap" and base.exists():
        mission, world, pairwise, routes, stage_t = raw_routes(preset, seed, engine, pickle.loads(base.read_bytes()))
    else:
        mission, world, pairwise, routes, stage_t = raw_routes(preset, seed, engine)
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps((mission, pairwise, routes, stage_t)))
    return mission, world, pairwise, routes, stage_t


def limit_violations(route: TimedRoute, uav: UAV) -> int:
    """Samples (every 0.05 s) whose finite-difference speed, acceleration or climb exceeds a limit."""
    t = route.delay + np.arange(0.0, route.duration, CHECK_DT)
    p, _, _ = route.state(t)
    v = np.diff(p, axis=0) / CHECK_DT
    a = np.diff(p, 2, axis=0) / CHECK_DT**2
    tol = 1 + 1e-6
    bad = int(np.sum(np.linalg.norm(v, axis=1) > uav.max_speed * tol))
    bad += int(np.sum(v[:, 2] > uav.max_climb_rate * tol) + np.sum(-v[:, 2] > uav.max_descent_rate * tol))
    bad += int(np.sum(np.linalg.norm(a, axis=1) > uav.max_accel * (1 + 1e-3)))
    return bad


def _leg_checks(mission: Mission, world: World, uav: UAV, legs: list[SmoothedLeg]) -> tuple[list[float], int, int, int]:
    """Each leg's exact minimum clearance over 20,000 samples, and how many legs keep the margin in the region,
    exceed the UAV's curvature limit, and fell back to another method."""
    clear: list[float] = []
    certified = 0
    for leg in legs:
        pts = leg.curve.at_s(np.linspace(0.0, leg.curve.length, 20000))
        c = float(world.clearance(pts).min())
        inside = bool(np.all(pts[:, 2] <= mission.ceiling_of(uav) + 1e-9) and np.all(pts[:, 2] >= -1e-9))
        certified += int(c >= mission.safety_margin and inside)
        clear.append(c)
    over_limit = sum(int(leg.max_curvature > uav.max_curvature * (1 + 1e-9)) for leg in legs)
    fallbacks = sum(int(leg.fallback is not None) for leg in legs)
    return clear, certified, over_limit, fallbacks


def evaluate(mission: Mission, world: World, pairwise: PairwisePaths, routes: Routes, method: str,
             settings: PlannerSettings) -> dict[str, Any]:
    s = settings.smoothing.model_copy(update={"method": method})
    lengths, kappas, times, straight, clear, scale_times = [], [], [], [], [], []
    certified = over_limit = fallbacks = violations = 0
    leg_lengths: list[float] = []
    nodes = np.asarray(mission.node_positions())
    for u, route in enumerate(routes.routes):
        if all(i == 0 for i in route):
            continue
        uav = mission.fleet[u]
        t0 = time.perf_counter()
        legs, timed, _ = smooth_uav(mission, world, pairwise, u, route, s)
        total = time.perf_counter() - t0
        assert timed is not None
        times.append(sum(leg.compute_time for leg in legs))
        scale_times.append(total - times[-1])  # time scaling and route assembly
        length = sum(leg.length for leg in legs)
        lengths.append(length)
        direct = sum(float(np.linalg.norm(nodes[q] - nodes[p])) for p, q in itertools.pairwise(route))
        straight.append(length / direct)
        kappas.append(max(estimated_max_curvature(leg.curve) for leg in legs))
        leg_lengths += [leg.length for leg in legs]
        leg_clear, leg_certified, leg_over, leg_fallbacks = _leg_checks(mission, world, uav, legs)
        clear += leg_clear
        certified, over_limit, fallbacks = certified + leg_certified, over_limit + leg_over, fallbacks + leg_fallbacks
        violations += limit_violations(timed, uav)
    return {
        "method": method,
        "routes": len(lengths),
        "legs": len(leg_lengths),
        "length_m": statistics.fmean(lengths),
        "max_curvature": statistics.fmean(kappas),
        "max_curvature_worst": max(kappas),
        "compute_s_per_route": statistics.fmean(times),
        "compute_s_per_route_max": max(times),
        "time_scaling_s_per_route": statistics.fmean(scale_times),
        "straightness": statistics.fmean(straight),
        "min_clearance_m": min(clear),
        "certified_pct": 100.0 * certified / len(leg_lengths),
        "legs_over_curvature_limit": over_limit,
        "fallbacks": fallbacks,
        "limit_violations": violations,
        "leg_lengths": leg_lengths,
    }


def taut_lengths(mission: Mission, world: World, pairwise: PairwisePaths, routes: Routes) -> list[float]:
    """Per leg (route order), the taut string of the raw leg at the margin: the shortest path in the raw
    path's corridor whose every segment keeps the margin (string pulling, then corner sliding on 2 m
    samples until no vertex moves), i.e. the bound on what smoothing inside that corridor can reach."""
    from planner.smoothing.shortcut import densify, length, pull, shortcut, slide
    from planner.smoothing.stage import route_paths

    out = []
    for u, route in enumerate(routes.routes):
        if all(i == 0 for i in route):
            continue
        for raw in route_paths(pairwise, u, route):
            p = shortcut(raw, world, mission.safety_margin, 2.0, 4)
            for _ in range(2):
                p = pull(slide(densify(p, 2.0), world, mission.safety_margin, 40), world, mission.safety_margin)
            out.append(length(p))
    return out


def other_engine_lengths(other: PairwisePaths, routes: Routes) -> list[float] | None:
    """Per leg (route order), the length of the other stage-1 engine's certified path of the same pair
    (None if that cache holds another stage-2 solution, whose legs differ)."""
    out = []
    for u, route in enumerate(routes.routes):
        if all(i == 0 for i in route):
            continue
        cls = other.geometry_class[u]
        for p, q in itertools.pairwise(route):
            path = other.paths.get((cls, p, q))
            if path is None:
                return None
            out.append(float(np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1).sum()))
    return out


def bound_row(rows: dict[str, dict[str, Any]], taut: list[float], other: list[float] | None) -> dict[str, Any]:
    """Mean per-route lengths of the taut strings and of the shortest certified leg found by any means."""
    n = rows["raw"]["routes"]
    candidates = [taut, *[rows[m]["leg_lengths"] for m in METHODS], *([other] if other else [])]
    best = [min(c) for c in zip(*candidates, strict=True)]
    return {"taut_length_m": sum(taut) / n, "best_certified_length_m": sum(best) / n,
            "other_engine_length_m": sum(other) / n if other else None}


def verdicts(engine: str, rows: dict[str, dict[str, Any]], bound: dict[str, Any]) -> list[str]:
    raw, ada, pap = rows["raw"], rows["adaptive"], rows["adaptive-paper"]
    dl = 100.0 * (ada["length_m"] / raw["length_m"] - 1.0)
    dk = 100.0 * (ada["max_curvature"] / raw["max_curvature"] - 1.0)
    out = [f"adaptive vs raw: length {dl:+.1f} %, max curvature {dk:+.1f} %; adaptive-paper (pure eq. 23-25): "
           f"length {100.0 * (pap['length_m'] / raw['length_m'] - 1.0):+.1f} %, max curvature "
           f"{100.0 * (pap['max_curvature'] / raw['max_curvature'] - 1.0):+.1f} %"]
    taut = 100.0 * (bound["taut_length_m"] / raw["length_m"] - 1.0)
    best = 100.0 * (bound["best_certified_length_m"] / raw["length_m"] - 1.0)
    out.append(f"  lower bound: taut strings of the raw legs at the margin {taut:+.1f} %; shortest certified leg "
               f"found by any means (taut string, any method, the other engine's path) {best:+.1f} % vs raw")
    if engine == "paper":
        out.append(f"  target length <= {PAPER['length']} %: {'met' if dl <= PAPER['length'] else 'NOT met'}; "
                   f"curvature <= {PAPER['curvature']} %: {'met' if dk <= PAPER['curvature'] else 'NOT met'}")
    else:
        ok = ada["length_m"] <= 1.02 * raw["length_m"]
        out.append(f"  target smoothed length <= 1.02 x raw: {'met' if ok else 'NOT met'} "
                   f"({ada['length_m'] / raw['length_m']:.3f} x)")
        out.append(f"  legs over the UAV curvature limit (eq. 25): {ada['legs_over_curvature_limit']}")
    for base in ("uniform", "fixed-knot"):
        b = rows[base]
        ok = ada["length_m"] < b["length_m"] and ada["max_curvature"] < b["max_curvature"]
        out.append(f"  better than {base} on length and curvature: {'met' if ok else 'NOT met'}")
    ok_t = ada["compute_s_per_route"] <= 0.42
    out.append(f"  adaptive compute {ada['compute_s_per_route']:.3f} s per route (max "
               f"{ada['compute_s_per_route_max']:.3f}): target <= 0.42 s {'met' if ok_t else 'NOT met'}")
    out.append(f"  certified legs: {ada['certified_pct']:.1f} %, limit violations: {ada['limit_violations']}")
    return out


def table(rows: dict[str, dict[str, Any]], bound: dict[str, Any]) -> list[str]:
    head = ("| Method | Length (m) | Max curvature (1/m) | Compute (CPU s/route) | Straightness | Min clearance (m) "
            "| Certified | Over kappa_max | Fallbacks | Limit violations |")
    lines = [head, "|" + "---|" * 10]
    for m in METHODS:
        r = rows[m]
        lines.append(
            f"| {m} | {r['length_m']:.1f} | {r['max_curvature']:.3f} | {r['compute_s_per_route']:.3f} | "
            f"{r['straightness']:.3f} | {r['min_clearance_m']:.2f} | {r['certified_pct']:.1f} % | "
            f"{r['legs_over_curvature_limit']} | {r['fallbacks']} | {r['limit_violations']} |")
    lines.append(f"| (bound) taut strings at the margin | {bound['taut_length_m']:.1f} |" + " |" * 8)
    lines.append(f"| (bound) shortest certified leg found | {bound['best_certified_length_m']:.1f} |" + " |" * 8)
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one small preset (paper-60-6) only")
    ap.add_argument("--presets", nargs="*", default=None)
    ap.add_argument("--engines", nargs="*", default=["paper", "roadmap"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=None, help="keep stage 1-2 results here between runs")
    args = ap.parse_args(argv)
    presets = args.presets or (["paper-60-6"] if args.quick else ["paper-60-6", "paper-120-12", "paper-240-24"])
    command = "python -m bench.table2_smoothing " + " ".join(argv if argv is not None else sys.argv[1:])
    results: dict[str, Any] = {"command": command.strip(), "machine": machine(),
                               "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "runs": []}
    md = ["# Stage 3: smoothing methods (paper Table 2)", "", f"Command: `{results['command']}`  ",
          f"Machine: {results['machine']}  ", f"Date: {results['date']}", "",
          "Paper (Table 2, one route): " + "; ".join(
              f"{k} {v[0]} m, {v[1]} 1/m, {v[2]} s, {v[3]}" for k, v in PAPER_ROWS.items()), ""]
    for engine in args.engines:
        for preset in presets:
            mission, world, pairwise, routes, stage_t = cached_raw_routes(preset, args.seed, engine, args.cache)
            rows = {m: evaluate(mission, world, pairwise, routes, m, mission.planner) for m in METHODS}
            other_engine = "roadmap" if engine == "paper" else "paper"
            other_path = None if args.cache is None else args.cache / f"table2-{preset}-{other_engine}-{args.seed}.pkl"
            other = None
            if other_path is not None and other_path.exists():
                other = other_engine_lengths(cached_raw_routes(preset, args.seed, other_engine, args.cache)[2], routes)
            bound = bound_row(rows, taut_lengths(mission, world, pairwise, routes), other)
            verdict = verdicts(engine, rows, bound)
            for r in rows.values():
                r.pop("leg_lengths")
            results["runs"].append({"preset": preset, "engine": engine, "seed": args.seed, **stage_t,
                                    "rows": rows, "bound": bound, "verdicts": verdict})
            md += [f"## {preset}, raw paths of stage-1 engine `{engine}` (seed {args.seed}; "
                   f"stage 1 roadmap {stage_t['stage1_roadmap_s']:.0f} s, paper-engine legs "
                   f"{stage_t['stage1_paper_legs_s']:.0f} s, stage 2 {stage_t['stage2_s']:.1f} s)", "",
                   *table(rows, bound), "", *[f"- {v}" for v in verdict], ""]
            print("\n".join(md[-(len(table(rows, bound)) + len(verdict) + 4):]), flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "table2_smoothing.md").write_text("\n".join(md) + "\n")
    (OUT / "table2_smoothing.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {OUT / 'table2_smoothing.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
