"""``make bench``: run every benchmark and collect their reports into docs/benchmarks.md.

Each benchmark module writes docs/bench/<name>.md (with its command, machine and date); this
runs them in a fixed order, each in its own process, and stitches the reports together.
"""

from __future__ import annotations

import argparse
import datetime as dt
import subprocess
import sys
import time
from pathlib import Path

from bench.common import machine

ROOT = Path(__file__).resolve().parent.parent
REPORTS = ROOT / "docs" / "bench"
OUT = ROOT / "docs" / "benchmarks.md"

# (module, title) in the order the paper presents them, then this project's own figures.
BENCHMARKS = [
    ("fig3_convergence", "Stage 1: convergence of the six metaheuristics (paper Fig. 3)"),
    ("path_reference", "Stage 1: path length against a near-optimal reference"),
    ("stage1_build", "Stage 1: matrix build time"),
    ("table1_fleet", "Stage 2: fleet planning (paper Table 1) with OR-Tools"),
    ("table2_smoothing", "Stage 3: smoothing methods (paper Table 2)"),
    ("deconfliction", "Stage 3: deconfliction"),
    ("upload", "GCS link: upload and verify timings"),
    ("sitl_upload", "GCS link on the real autopilots (ArduCopter / PX4 SITL): upload and verify timings"),
    ("sitl_flight", "Real autopilots: mission and trajectory flights on ArduCopter / PX4 SITL"),
    ("replan", "Re-planning when a vehicle drops out: loss to verified upload, F against planning from scratch"),
    ("service_load", "Service: load figures"),
    ("pipeline", "Whole pipeline: plan times, memory and the scaling curve"),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="pass --quick to every benchmark")
    ap.add_argument("--only", nargs="*", help="run only these benchmark modules")
    ap.add_argument("--collect-only", action="store_true", help="only rebuild docs/benchmarks.md")
    args = ap.parse_args(argv)
    failures: list[str] = []
    for module, _title in BENCHMARKS:
        if args.collect_only or (args.only and module not in args.only):
            continue
        if not (ROOT / "bench" / f"{module}.py").exists():
            print(f"-- bench.{module}: not present, skipped", flush=True)
            continue
        cmd = [sys.executable, "-m", f"bench.{module}", *(["--quick"] if args.quick else [])]
        print(f"-- {' '.join(cmd[1:])}", flush=True)
        started = time.perf_counter()
        rc = subprocess.call(cmd, cwd=ROOT)
        print(f"   exit {rc} after {time.perf_counter() - started:.0f} s", flush=True)
        if rc != 0:
            failures.append(module)
    collect()
    if failures:
        print(f"benchmarks that failed: {', '.join(failures)}", file=sys.stderr)
    return 1 if failures else 0


def collect() -> None:
    """Stitch docs/bench/*.md into docs/benchmarks.md, in the paper's order."""
    parts = [
        "# Benchmarks",
        "",
        f"Collected by `make bench` (`python -m bench.run_all`) on {dt.date.today().isoformat()}, {machine()}. "
        "Each section was written by the benchmark named in it, which states its own command, machine and "
        "date; rerun one alone with `.venv/bin/python -m bench.NAME`.",
        "",
    ]
    for module, title in BENCHMARKS:
        report = REPORTS / f"{module}.md"
        parts.append(f"## {title}")
        parts.append("")
        if report.exists():
            body = report.read_text().strip().splitlines()
            if body and body[0].startswith("# "):
                body = body[1:]
            text = "\n".join(body).replace("](", "](bench/").replace("](bench/http", "](http")
            parts.append(text.strip())
        else:
            parts.append(f"_Not run yet: `.venv/bin/python -m bench.{module}`._")
        parts.append("")
    OUT.write_text("\n".join(parts))
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    sys.exit(main())
