"""City districts from GeoJSON: import + validation time, and stage 1 with the planning corridor.

1. A 5,000-footprint district (``planner.scenarios.district_mission``: courtyards, multipolygons,
   bow-tie rings to repair, three no-fly zones) as a GeoJSON file: ``gcs import`` (decode, convert,
   validate), the median of ``--repeats`` runs. Target: <= 5 s.
2. Stage 1 (``build_pairwise_paths``, a 2-worker pool) on that district with 12 tasks within 300 m of
   the depot: the corridor keeps the footprints near the mission out of the hot loop; split and the
   corridor size reported. Target: within stage 1's target (paper-240-24: <= 60 s).
3. Baseline in the same process: stage 1 on a 1,500-footprint district with and without the corridor
   (the whole world in the roadmap); the ratio is the corridor's gain. (5,000 footprints without the
   corridor take minutes and gigabytes on this machine: not run.)

    .venv/bin/python -m bench.world_import [--repeats 3] [--skip-baseline] [--skip-stage1]

Writes docs/bench/world_import.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from bench.common import publish, run_meta
from gcs.commands.import_ import read
from planner.context import PlanContext
from planner.model import Mission
from planner.parallel import ProcessPool
from planner.paths import matrix
from planner.scenarios import district_mission
from planner.validation import validate_mission

OUT = Path(__file__).resolve().parent.parent / "docs" / "bench"


def _stage1(mission: Mission, corridor: bool) -> dict[str, float]:
    saved = matrix.CORRIDOR_MIN_OBSTACLES
    if not corridor:
        matrix.CORRIDOR_MIN_OBSTACLES = 10**9
    try:
        pool = ProcessPool(2)
        t = time.perf_counter()
        pw = matrix.build_pairwise_paths(mission, context=PlanContext(executor=pool))
        wall = time.perf_counter() - t
    finally:
        matrix.CORRIDOR_MIN_OBSTACLES = saved
    out = {"wall_s": round(wall, 2), "forbidden_pairs": float(len(pw.reasons))}
    out.update({k: round(v, 2) for k, v in pw.timings.items()})
    return out


def _district_file() -> tuple[bytes, dict[str, Any], int]:
    """The 5,000-footprint district as one GeoJSON file (depot and tasks as points), the mission's other
    fields, and the number of features of the footprint collection."""
    data = district_mission(1, n_buildings=5000, n_tasks=12, n_uavs=3)
    fc = data.pop("geojson")
    base = {k: v for k, v in data.items() if k not in ("depot", "tasks")}
    nodes = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [d["position"]["lon"],
                                                                               d["position"]["lat"]]},
              "properties": {"kind": kind, "alt": d["position"]["alt"], "alt_ref": d["position"]["alt_ref"],
                             **({"id": d["id"], "service_time": d["service_time"]} if kind == "task" else {})}}
             for kind, d in [("depot", data["depot"]), *(("task", t) for t in data["tasks"])]]
    raw = json.dumps({"type": "FeatureCollection", "features": [*nodes, *fc["features"]]}).encode()
    return raw, base, len(fc["features"])


def _import_validate(raw: bytes, base: dict[str, Any], features: int, repeats: int) -> tuple[dict[str, Any], Mission]:
    """``gcs import`` + validation of the file ``repeats`` times: wall and CPU seconds, and the mission."""
    times: list[float] = []
    cpu: list[float] = []
    report = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        imported = read("geojson", raw, base)
        report = validate_mission(imported.mission)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    assert report is not None and report.ok and report.mission is not None, report
    mission = report.mission
    repaired = sum(1 for p in report.problems if p.kind == "repaired")
    row = {"footprints": 5000, "features": features, "obstacles": len(mission.obstacles),
           "repaired": repaired, "file_mb": round(len(raw) / 1e6, 2),
           "median_s": round(statistics.median(times), 3), "runs_s": [round(x, 3) for x in times],
           "median_cpu_s": round(statistics.median(cpu), 3), "runs_cpu_s": [round(x, 3) for x in cpu],
           "target_s": 5.0}
    return row, mission


def _baseline() -> dict[str, Any]:
    """Stage 1 on a 1,500-footprint district with and without the corridor."""
    small = Mission.model_validate(district_mission(1, n_buildings=1500, n_tasks=12, n_uavs=3))
    with_c = _stage1(small, corridor=True)
    without = _stage1(small, corridor=False)
    return {"corridor": with_c, "whole_world": without,
            "ratio_whole_over_corridor": round(without["wall_s"] / with_c["wall_s"], 2)}


def _markdown(rows: dict[str, Any], meta: dict[str, Any]) -> str:
    iv = rows["import_validate"]
    lines = [
        "# City districts from GeoJSON", "",
        f"{meta['date']}, {meta['machine']}, load average {meta['load_average']} at the end "
        "(the 2 cores are shared: wall times are several times the CPU cost); "
        f"`{meta['command']}`", "",
        "| measure | value | target |", "| --- | --- | --- |",
        f"| import + validate, {iv['footprints']} footprints ({iv['features']} features, {iv['file_mb']} MB, "
        f"{iv['obstacles']} obstacles, {iv['repaired']} rings repaired) | median {iv['median_s']} s wall of "
        f"{iv['runs_s']}, {iv['median_cpu_s']} s CPU | <= 5 s: {'met' if iv['median_s'] <= 5 else 'NOT met'} |",
    ]
    if "stage1_5000" in rows:
        s1 = rows["stage1_5000"]
        lines.append(
            f"| stage 1, 12 tasks, 3 UAVs, {int(s1['corridor_obstacles'])} of {iv['obstacles']} obstacles in the "
            f"corridor | {s1['wall_s']} s (roadmap {s1['roadmap']}, search {s1['search']}, refinement "
            f"{s1['refinement']}, certification {s1['certification']}) | <= 60 s: "
            f"{'met' if s1['wall_s'] <= 60 else 'NOT met'} |")
    if "stage1_1500" in rows:
        b = rows["stage1_1500"]
        lines.append(f"| stage 1, 1,500 footprints: corridor / whole world | {b['corridor']['wall_s']} s / "
                     f"{b['whole_world']['wall_s']} s (x{b['ratio_whole_over_corridor']}) | |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-baseline", action="store_true")
    ap.add_argument("--skip-stage1", action="store_true", help="import + validate only (implies --skip-baseline)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    raw, base, features = _district_file()
    import_row, mission = _import_validate(raw, base, features, args.repeats)
    rows: dict[str, Any] = {"import_validate": import_row}
    if not args.skip_stage1:
        rows["stage1_5000"] = _stage1(mission, corridor=True)
        if not args.skip_baseline:
            rows["stage1_1500"] = _baseline()
    meta = run_meta(".venv/bin/python -m bench.world_import")
    publish(args.out, "world_import", _markdown(rows, meta), meta["command"], {"meta": meta, "rows": rows})


if __name__ == "__main__":
    main()
