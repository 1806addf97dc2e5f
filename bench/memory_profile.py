"""Where the pipeline's memory goes: RSS at every stage boundary and tracemalloc's top entries.

One cold plan of a preset in this process (a fresh path database), run under ``tracemalloc``
(Python allocations, numpy's buffers included). A snapshot is taken at each stage boundary the
progress protocol reports (stage 1 done, stage 2 after the partition, after the exchange, stage 3
start); the one with the most traced memory is the profile's peak and its top entries are printed.

    .venv/bin/python -m bench.memory_profile paper-480-48          # ~2x slower than a plain run
    .venv/bin/python -m bench.memory_profile paper-480-48 --no-trace  # RSS per stage only
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

from planner.context import PlanContext


def _rss_mb() -> tuple[float, float]:
    """(current RSS, peak RSS) of this process, MB, from /proc/self/status."""
    fields = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        k, _, v = line.partition(":")
        if k in ("VmRSS", "VmHWM"):
            fields[k] = float(v.split()[0]) / 1024
    return fields.get("VmRSS", 0.0), fields.get("VmHWM", 0.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("preset")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--no-trace", action="store_true")
    args = ap.parse_args(argv)

    from gcs.pathdb import open_path_store
    from planner.parallel import make_executor
    from planner.pipeline import plan_mission
    from planner.scenarios import generate

    mission = generate(args.preset, args.seed)
    trace = not args.no_trace
    if trace:
        tracemalloc.start(4)
    rec = _Recorder(trace, args.top)
    with tempfile.TemporaryDirectory() as tmp:
        context = PlanContext(store=open_path_store(Path(tmp) / "db"), executor=make_executor(0, None))
        plan = plan_mission(mission, None, rec.progress, context)
    rec.mark("end")
    print(json.dumps({"preset": args.preset, "F": plan.objective.F, "timings": plan.timings.get("total")}))
    if trace and "snap" in rec.best:
        _print_top(rec.best, args.top)
    return 0


class _Recorder:
    """Memory at the stage boundaries, from the plan's progress: RSS, its peak and (traced) the Python heap,
    with the allocation sites of the largest heap printed as it grows."""

    def __init__(self, trace: bool, top: int) -> None:
        self.trace = trace
        self.top = top
        self.events: list[dict[str, Any]] = []
        self.best: dict[str, Any] = {"traced": -1.0}
        self.last: tuple[str, int] = ("", -1)
        self.started = time.perf_counter()

    def mark(self, label: str) -> None:
        rss, hwm = _rss_mb()
        ev: dict[str, Any] = {"at": label, "t": round(time.perf_counter() - self.started, 2),
                              "rss_mb": round(rss, 1), "peak_rss_mb": round(hwm, 1)}
        if self.trace:
            cur, peak = tracemalloc.get_traced_memory()
            ev |= {"traced_mb": round(cur / 2**20, 1), "traced_peak_mb": round(peak / 2**20, 1)}
            if cur > self.best["traced"]:
                self.best.update(traced=cur, at=label, snap=tracemalloc.take_snapshot())
                _print_top(self.best, self.top)  # printed as it happens: a long run can be read before it ends
        self.events.append(ev)
        print(json.dumps(ev), flush=True)

    def progress(self, stage: str, done: int, total: int) -> None:
        last = self.last
        if stage == "stage1" and done == total and last != ("stage1", total):
            self.mark("stage1 done")
        elif stage == "stage2" and done in (1, 3) and last != (stage, done):
            self.mark(f"stage2 step {done}/4")
        elif stage.startswith("stage3") and not last[0].startswith("stage3"):
            self.mark("stage3 start")
        self.last = (stage, done)


def _print_top(best: dict[str, Any], top: int) -> None:
    print(f"\ntracemalloc top {top} at '{best['at']}' ({best['traced'] / 2**20:.0f} MB traced):")
    for stat in best["snap"].statistics("lineno")[:top]:
        frame = stat.traceback[0]
        print(f"  {stat.size / 2**20:8.1f} MB  {stat.count:>9} blocks  {frame.filename.split('/work/')[-1]}:"
              f"{frame.lineno}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
