"""Path length of stage 1's engines against a near-optimal reference, on the paper's scenario worlds.

The reference for a pair is the shorter of two heavy searches, each pulled taut by 40 rounds of
the certified refinement, then twice subdivided and pulled again so it can wrap round the inflated
(rounded) corners: (a) from the path of a fine visibility roadmap (10 altitude layers per obstacle,
roof nodes every 10 m, 32-gon cylinders, 60 neighbours per node, 200 attachments per mission node)
searched with Dijkstra, (b) from the product's own path: the best path known. Both keep the same
planning clearance (margin + extra clearance), so ratios compare like with like. Pairs in line of
sight are optimal by construction (straight) and are left out of the ratios.

Cross-check: OMPL's InformedRRT* (1 s a pair, the same clearance test) on a few blocked pairs per
world; if the reference is near-optimal it should not beat it.

Engines: ``roadmap`` (the default) through the real builder ``build_pairwise_paths`` on a
sub-mission holding the sampled tasks (a path depends only on world, class, endpoints and settings,
so this is exactly what the full build produces for those pairs); ``paper``, one randomly
initialised 50 x 50 DE + E-WOA run per pair, on a smaller sample because it costs seconds a pair.

    .venv/bin/python -m bench.path_reference [--quick]

Writes docs/bench/path_reference.{md,json}.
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
from numpy.typing import NDArray

from bench.common import machine
from planner.context import PlanContext
from planner.model import Mission
from planner.parallel import ProcessPool
from planner.paths.matrix import build_pairwise_paths
from planner.paths.roadmap import RoadmapSettings, attach, build_roadmap, path_length, refine, seed_paths
from planner.paths.types import PairwisePaths
from planner.scenarios import generate
from planner.settings import PathSettings
from planner.world import World

OUT = Path(__file__).resolve().parent.parent / "docs" / "bench"
WORLDS = ["paper-60-6:1", "paper-120-12:2", "paper-240-24:3"]
FINE = RoadmapSettings(altitudes=10, roof_spacing=10.0, neighbours=60, attach=200, cylinder_sides=32)


def sub_mission(mission: Mission, keep: list[int]) -> Mission:
    """The mission with only the tasks ``keep`` (indices into mission.tasks)."""
    data = mission.model_dump(by_alias=True)
    data["tasks"] = [data["tasks"][i] for i in keep]
    return Mission.model_validate(data)


def reference(
    world: World,
    points: np.ndarray,
    pairs: np.ndarray,
    clearance: float,
    ceiling: float,
    product: list[np.ndarray],
) -> list[np.ndarray | None]:
    """Per pair the shorter of two heavy searches: the fine roadmap's path and the product's path,
    each pulled taut for 40 rounds, subdivided twice and pulled again (see the module doc)."""
    rm = build_roadmap(world, clearance, ceiling, FINE)
    att = attach(world, rm, points, np.minimum(world.clearance(points), clearance))
    seeds = seed_paths(rm, points, att, pairs)
    fine = _heavy(world, [s if s is not None else product[k] for k, s in enumerate(seeds)], clearance, ceiling)
    own = _heavy(world, product, clearance, ceiling)
    return [f if path_length(f) < path_length(o) else o for f, o in zip(fine, own, strict=True)]


def _heavy(world: World, lines: list[np.ndarray], clearance: float, ceiling: float) -> list[np.ndarray]:
    need = np.full(len(lines), clearance)
    lines = refine(world, lines, need, ceiling, rounds=40, tries=8)
    for _ in range(2):
        lines = [np.vstack([_halves(p), p[-1:]]) for p in lines]
        lines = refine(world, lines, need, ceiling, rounds=40, tries=8)
    return lines


def seeded_de_ewoa(
    world: World,
    line: np.ndarray,
    clearance: float,
    ceiling: float,
    mission: Mission,
    settings: PathSettings,
    seed: int,
) -> np.ndarray | None:
    """The product's path as one member of a 50 x 50 DE + E-WOA population on eq. 8 (what the issue's
    'roadmap seeds refined by DE + E-WOA' would do); None if the result is not feasible."""
    from planner.paths.cost import PathCost
    from planner.paths.metaheuristics import optimise

    cost = PathCost(
        world,
        line[0],
        line[-1],
        clearance,
        ceiling,
        mission.bounds,
        settings.weights,
        settings.waypoints,
        settings.risk_distance,
    )
    x0 = cost.encode(line)[None, :]
    res = optimise("de_ewoa", cost, settings.population, settings.iterations, np.random.default_rng(seed), x0)
    return cost.decode(res.best_x) if cost.is_feasible(res.best_x) else None


def ompl_lengths(
    world: World, points: np.ndarray, pairs: list[tuple[int, int]], clearance: float, ceiling: float, seconds: float
) -> list[float]:
    """Cross-check: OMPL's InformedRRT* for ``seconds`` per pair (NaN where it finds nothing or OMPL is absent).

    Validity is the same exact clearance test at points; motions are checked at 0.5 m steps.
    """
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        return [float("nan")] * len(pairs)
    ou.setLogLevel(ou.LOG_NONE)
    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    hi = world.bounds_max.copy()
    hi[2] = min(hi[2], ceiling)
    for axis in range(3):
        bounds.setLow(axis, float(world.bounds_min[axis]))
        bounds.setHigh(axis, float(hi[axis]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def valid(state: object) -> bool:
        p = np.array([[state[0], state[1], state[2]]])  # type: ignore[index]
        return bool(world.clearance(p)[0] >= clearance)

    si.setStateValidityChecker(valid)
    si.setStateValidityCheckingResolution(0.5 / float(np.linalg.norm(hi - world.bounds_min)))
    si.setup()
    out: list[float] = []
    for i, j in pairs:
        start, goal = si.allocState(), si.allocState()
        for axis in range(3):
            start[axis] = float(points[i][axis])
            goal[axis] = float(points[j][axis])
        ss = og.SimpleSetup(si)
        ss.setStartAndGoalStates(start, goal)
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        ss.setPlanner(og.InformedRRTstar(si))
        solved = ss.solve(seconds)
        exact = solved and ss.haveExactSolutionPath()
        out.append(float(ss.getSolutionPath().length()) if exact else float("nan"))
    return out


def _halves(p: np.ndarray) -> np.ndarray:
    """Each segment's start and midpoint, interleaved: (2 (k - 1), 3)."""
    mids = (p[:-1] + p[1:]) / 2
    return np.stack([p[:-1], mids], axis=1).reshape(-1, 3)


@dataclass(frozen=True)
class _Sample:
    """The sampled tasks of one world and what every planner compared on it shares."""

    mission: Mission  # the whole generated world
    keep: list[int]  # the sampled tasks
    sub: Mission
    world: World
    settings: PathSettings
    clearance: float
    ceiling: float
    cls: str  # the geometry class of the product's paths
    points: NDArray[np.float64]


def _sample(spec: str, n_tasks: int, seed: int) -> _Sample:
    preset, world_seed = spec.split(":")
    mission = generate(preset, int(world_seed))
    rng = np.random.default_rng(seed)
    keep = sorted(rng.choice(len(mission.tasks), size=min(n_tasks, len(mission.tasks)), replace=False).tolist())
    sub = sub_mission(mission, keep)
    settings = PathSettings()
    ceiling = sub.ceiling_of(sub.fleet[0])
    return _Sample(mission, keep, sub, World.from_mission(sub), settings, sub.safety_margin + settings.extra_clearance,
                   ceiling, f"margin{sub.safety_margin:g}-ceiling{ceiling:g}", np.array(sub.node_positions()))


def run_world(spec: str, n_tasks: int, n_paper: int, n_ompl: int, seed: int) -> dict[str, Any]:
    s = _sample(spec, n_tasks, seed)
    t = time.perf_counter()
    product = build_pairwise_paths(s.sub, s.settings, context=PlanContext(executor=ProcessPool(0)))
    t_product = time.perf_counter() - t
    iu, ju = np.triu_indices(len(s.points), 1)
    blocked = [(i, j) for i, j in zip(iu.tolist(), ju.tolist(), strict=True)
               if (s.cls, i, j) in product.paths and len(product.paths[(s.cls, i, j)]) > 2]
    pairs = np.array(blocked, dtype=np.int64).reshape(-1, 2)
    t = time.perf_counter()
    seeds = [product.paths[(s.cls, i, j)] for i, j in blocked]
    ref = reference(s.world, s.points, pairs, s.clearance, s.ceiling, seeds)
    t_ref = time.perf_counter() - t
    rows: list[dict[str, Any]] = []
    for k, (i, j) in enumerate(blocked):
        mine = path_length(product.paths[(s.cls, i, j)])
        found = ref[k]
        best = path_length(found) if found is not None else float("inf")
        rows.append({"pair": [i, j], "roadmap": mine, "reference": min(mine, best)})
    # Cross-check of the reference with a sampling planner (1 s a pair) on the first few blocked pairs.
    sample = blocked[:n_ompl]
    t = time.perf_counter()
    ompl = ompl_lengths(s.world, s.points, sample, s.clearance, s.ceiling, 1.0)
    t_ompl = time.perf_counter() - t
    ompl_rows = [
        {"pair": [i, j], "ompl": length, "reference": rows[k]["reference"]}
        for k, ((i, j), length) in enumerate(zip(sample, ompl, strict=True))
    ]
    paper, t_paper, paper_rows = _paper_rows(s, n_paper, product, blocked, rows, seed)
    return {
        "world": spec,
        "tasks": len(s.keep),
        "blocked_pairs": len(blocked),
        "all_pairs": len(iu),
        "product_seconds": t_product,
        "reference_seconds": t_ref,
        "paper_seconds": t_paper,
        "paper_blocked_pairs": sum(1 for (c, i, j), ln in paper.paths.items() if c == s.cls and i < j and len(ln) > 2),
        "paper_forbidden": len([k for k in paper.reasons if k[1] < k[2]]),
        "ompl_seconds": t_ompl,
        "rows": rows,
        "paper_rows": paper_rows,
        "ompl_rows": ompl_rows,
    }


def _paper_rows(
    s: _Sample, n_paper: int, product: PairwisePaths, blocked: list[tuple[int, int]], rows: list[dict[str, Any]],
    seed: int,
) -> tuple[PairwisePaths, float, list[dict[str, Any]]]:
    """The paper's engine on the first ``n_paper`` sampled tasks (and its seconds), and on each pair it shares
    with the product's blocked pairs its length, the seeded DE + E-WOA's and the reference."""
    paper_sub = sub_mission(s.mission, s.keep[:n_paper])
    t = time.perf_counter()
    paper_settings = s.settings.model_copy(update={"engine": "paper"})
    paper = build_pairwise_paths(paper_sub, paper_settings, context=PlanContext(executor=ProcessPool(0)))
    seconds = time.perf_counter() - t
    out: list[dict[str, Any]] = []
    lookup = {(tuple(s.points[i]), tuple(s.points[j])): k for k, (i, j) in enumerate(blocked)}
    ppts = np.array(paper_sub.node_positions())
    for (c, i, j), line in paper.paths.items():
        if c != s.cls or i >= j or len(line) <= 2:
            continue
        hit = lookup.get((tuple(ppts[i]), tuple(ppts[j])))
        if hit is None:
            continue
        i0, j0 = rows[hit]["pair"]
        seeded = seeded_de_ewoa(s.world, product.paths[(s.cls, i0, j0)], s.clearance, s.ceiling, s.sub, s.settings,
                                seed)
        out.append({
            "pair": rows[hit]["pair"],
            "paper": path_length(line),
            "seeded": path_length(seeded) if seeded is not None else float("nan"),
            "reference": rows[hit]["reference"],
        })
    return paper, seconds, out


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    rows = [r for w in results for r in w["rows"]]
    prow = [r for w in results for r in w["paper_rows"]]
    ratio = np.array([r["roadmap"] / r["reference"] for r in rows]) if rows else np.zeros(0)
    pr = np.array([r["paper"] / r["reference"] for r in prow]) if prow else np.zeros(0)
    sr = np.array([r["seeded"] / r["reference"] for r in prow if np.isfinite(r["seeded"])]) if prow else np.zeros(0)
    orow = [r for w in results for r in w["ompl_rows"] if np.isfinite(r["ompl"])]
    om = np.array([r["ompl"] / r["reference"] for r in orow]) if orow else np.zeros(0)

    def stats(x: np.ndarray) -> dict[str, float]:
        if len(x) == 0:
            return {"n": 0}
        return {
            "n": len(x),
            "min": float(x.min()),
            "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90)),
            "max": float(x.max()),
            "mean": float(x.mean()),
        }

    tried = sum(len(w["ompl_rows"]) for w in results)
    return {"roadmap": stats(ratio), "paper": stats(pr), "seeded": stats(sr), "ompl": stats(om), "ompl_tried": tried}


def _ratio_rows(summary: dict[str, Any]) -> list[str]:
    """One row per engine that ran: its length ratios to the reference."""
    r, p, sd, o = summary["roadmap"], summary["paper"], summary["seeded"], summary["ompl"]
    out: list[str] = []
    if r["n"]:
        out.append(
            f"| roadmap (default) | {r['n']} | {r['median']:.4f} | {r['p90']:.4f} | {r['max']:.4f} "
            "| median <= 1.01, p90 <= 1.03 |"
        )
    if sd["n"]:
        out.append(
            f"| roadmap path seeding a 50 x 50 DE+E-WOA on eq. 8 (same pairs as paper) | {sd['n']} "
            f"| {sd['median']:.4f} | {sd['p90']:.4f} | {sd['max']:.4f} "
            "| eq. 8 trades length for clearance and smoothness |"
        )
    if o["n"]:
        out.append(
            f"| cross-check: OMPL InformedRRT*, 1 s a pair ({o['n']} solved of {summary['ompl_tried']}) | {o['n']} "
            f"| {o['median']:.4f} | {o['p90']:.4f} | {o['max']:.4f} | >= 1 if the reference is near-optimal "
            f"(min {o['min']:.4f}) |"
        )
    if p["n"]:
        out.append(
            f"| paper (50 x 50 DE+E-WOA, random init) | {p['n']} | {p['median']:.4f} | {p['p90']:.4f} "
            f"| {p['max']:.4f} | (paper: ~1.09) |"
        )
    return out


def markdown(summary: dict[str, Any], results: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    lines = [
        "# Stage 1: path length against a near-optimal reference",
        "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}  ",
        f"Date: {meta['date']}",
        "",
        "Ratio = engine path length / reference length, over pairs NOT in line of sight (those are",
        "straight and optimal). Reference: per pair the shorter of a fine roadmap + Dijkstra path and the",
        "product's path, each refined 40 rounds, subdivided twice and refined again (bench/path_reference.py).",
        "",
        "| engine | pairs | median | p90 | max | target |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    lines += _ratio_rows(summary)
    lines += [
        "",
        "| world | tasks sampled | blocked pairs / all | product s | reference s | paper engine s (blocked pairs) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for w in results:
        lines.append(
            f"| {w['world']} | {w['tasks']} | {w['blocked_pairs']} / {w['all_pairs']} | {w['product_seconds']:.1f} "
            f"| {w['reference_seconds']:.1f} | {w['paper_seconds']:.1f} ({w['paper_blocked_pairs']}, "
            f"{w['paper_forbidden']} forbidden) |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one world, 8 tasks, 3 for the paper engine")
    ap.add_argument("--worlds", nargs="+", default=WORLDS, help="preset:seed scenario worlds")
    ap.add_argument("--tasks", type=int, default=24, help="tasks sampled per world (all their pairs are used)")
    ap.add_argument("--paper-tasks", type=int, default=4, help="tasks of the sample given to the paper engine")
    ap.add_argument("--ompl-pairs", type=int, default=8, help="blocked pairs cross-checked with OMPL per world")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.worlds, args.tasks, args.paper_tasks, args.ompl_pairs = args.worlds[:1], 8, 3, 3
    t0 = time.perf_counter()
    results = [run_world(w, args.tasks, args.paper_tasks, args.ompl_pairs, args.seed) for w in args.worlds]
    summary = summarise(results)
    meta = {
        "command": ".venv/bin/python -m bench.path_reference"
        + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip(),
        "machine": machine(),
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "elapsed": time.perf_counter() - t0,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    name = "path_reference" if not args.quick else "path_reference_quick"
    (args.out / f"{name}.json").write_text(json.dumps({"meta": meta, "summary": summary, "worlds": results}, indent=1))
    text = markdown(summary, results, meta)
    (args.out / f"{name}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
