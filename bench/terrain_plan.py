"""Planning over a DEM: the ground's staircase as it was (exact cell outlines everywhere) against the faster
forms (outlines simplified outwards; a coarse far field away from the mission), same process, same run.

Each variant still contains the ground (``planner.world.terrain``: a simplified outline is kept only where
shapely confirms it contains the exact one; the far field takes block maxima), so the plans stay certified.
Missions: ``configs/missions/valley.json`` (3 tasks over a ridge and a valley) and a 2,000-footprint district
over a DEM (``tests/planner/test_terrain_district.py``, 5 tasks, 2 UAVs). Figures: obstacles and terrain
vertices, stage 1 / stage 3 / total wall seconds of ``plan_mission`` (a 2-worker pool), its CPU seconds (this
process and the pool's workers: steadier than wall on a shared machine), the ratio to the exact staircase.

    .venv/bin/python -m bench.terrain_plan [--quick] [--variant exact ...]   # --quick: the valley only

Writes docs/bench/terrain_plan.{md,json}.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.common import publish, run_meta
from gcs.terrain import parse_mission_file
from planner import geo
from planner.context import PlanContext
from planner.model import Mission
from planner.parallel import ProcessPool
from planner.pipeline import plan_mission

OUT = Path(__file__).resolve().parent.parent / "docs" / "bench"
VALLEY = Path(__file__).resolve().parent.parent / "configs" / "missions" / "valley.json"
VARIANTS: dict[str, tuple[float, bool]] = {  # name -> (outline cells, coarse far field)
    "exact": (0.0, False),
    "outline": (1.0, False),
    "outline+far": (1.0, True),
}


def _with(variant: str, read: Callable[[], Mission]) -> Mission:
    saved = geo.OUTLINE_CELLS, geo.COARSE_FAR_FIELD
    geo.OUTLINE_CELLS, geo.COARSE_FAR_FIELD = VARIANTS[variant]
    try:
        return read()
    finally:
        geo.OUTLINE_CELLS, geo.COARSE_FAR_FIELD = saved


def _valley() -> Mission:
    report = parse_mission_file(VALLEY.read_bytes(), VALLEY)
    assert report.ok and report.mission is not None, [str(p) for p in report.errors]
    mission: Mission = report.mission
    return mission


def _district(tmp: Path) -> Callable[[], Mission]:
    from tests.planner.test_terrain_district import district_over_dem

    def read() -> Mission:
        mission: Mission = district_over_dem(tmp, n_buildings=2000, n_tasks=5, n_uavs=2)[1]
        return mission

    return read


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and its finished children (the pool's workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _run(mission: Mission) -> dict[str, Any]:
    terrain = [o for o in mission.obstacles if str(o.id).startswith("terrain:")]
    vertices = sum(len(o.polygon) for o in terrain if o.kind == "prism")
    t, cpu = time.perf_counter(), _cpu_s()
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(2)))
    wall, cpu = time.perf_counter() - t, _cpu_s() - cpu
    assert plan.unassigned == [], plan.unassigned
    return {"obstacles": len(mission.obstacles), "terrain_slabs": len(terrain), "terrain_vertices": vertices,
            "stage1_s": round(plan.timings.get("stage1", 0.0), 2),
            "roadmap_s": round(plan.timings.get("stage1.roadmap", 0.0), 2),
            "stage3_s": round(plan.timings.get("stage3", 0.0), 2), "total_s": round(wall, 2),
            "cpu_s": round(cpu, 2), "F": round(plan.objective.F, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--variant", action="append", choices=list(VARIANTS), help="only these staircases")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    rows: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases: dict[str, Callable[[], Mission]] = {"valley (3 tasks)": _valley}
        if not args.quick:
            cases["district 2,000 footprints over a DEM (5 tasks)"] = _district(Path(tmp))
        for case, read in cases.items():
            rows[case] = {}
            for variant in args.variant or VARIANTS:
                rows[case][variant] = _run(_with(variant, read))
                print(case, variant, rows[case][variant], flush=True)
            base = rows[case].get("exact", {}).get("total_s", float("nan"))
            for r in rows[case].values():
                r["ratio_exact_over_this"] = round(base / r["total_s"], 2)
    meta = run_meta(".venv/bin/python -m bench.terrain_plan" + (" --quick" if args.quick else "")
                    + "".join(f" --variant {v}" for v in args.variant or []))
    lines = ["# Planning over a DEM: the ground's staircase", "",
             f"{meta['date']}, {meta['machine']}, load average {meta['load_average']} at the end (2 shared cores: "
             f"wall times move with the load); `{meta['command']}`", "",
             "| mission | staircase | terrain slabs / vertices | stage 1 (roadmap) s | stage 3 s | total s | CPU s | "
             "exact / this |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for case, variants in rows.items():
        for variant, r in variants.items():
            lines.append(f"| {case} | {variant} | {r['terrain_slabs']} / {r['terrain_vertices']} | {r['stage1_s']} "
                         f"({r['roadmap_s']}) | {r['stage3_s']} | {r['total_s']} | {r['cpu_s']} | "
                         f"x{r['ratio_exact_over_this']} |")
    publish(args.out, "terrain_plan", "\n".join(lines) + "\n", meta["command"], {"meta": meta, "rows": rows})


if __name__ == "__main__":
    main()
