"""``gcs plan MISSION.json -o PLAN.json``: all three stages, with a progress bar on a terminal."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from gcs.commands.validate import EXIT_INVALID, read_text


def add_planning_options(p: argparse.ArgumentParser) -> None:
    """The options every planning command shares (contract: --path-db, --dask)."""
    p.add_argument("--path-db", type=Path, help="directory of the stage-1 path database (default: user data dir)")
    p.add_argument("--dask", metavar="tcp://HOST:PORT", help="run stage 1 on this Dask scheduler")
    p.add_argument("--config", type=Path, help="planner settings TOML (default: built-in, see configs/planner.toml)")
    p.add_argument("--workers", type=int, help="stage-1 process-pool size (default: one per core)")


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser("plan", help="plan a mission: paths, routes, trajectories")
    p.add_argument("mission", type=Path, help="mission JSON file")
    p.add_argument("-o", "--output", type=Path, required=True, help="plan JSON file to write")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_planning_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gcs.console import progress_bar
    from gcs.pathdb import open_path_store
    from gcs.planner_config import ConfigError, load_planner_settings
    from planner.parallel import make_executor
    from planner.pipeline import plan_mission
    from planner.validation import parse_mission_text

    text = read_text(args.mission)
    if text is None:
        return EXIT_INVALID
    report = parse_mission_text(text)
    if not report.ok or report.mission is None:
        for problem in report.errors:
            print(f"error: {problem}", file=sys.stderr)
        print(f"{args.mission}: not planned; fix the problems above (gcs validate lists them)", file=sys.stderr)
        return EXIT_INVALID
    try:
        settings = load_planner_settings(args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    if args.workers is not None:
        settings.paths.workers = args.workers
    mission = report.mission
    store = open_path_store(args.path_db)
    executor = make_executor(settings.paths.workers, args.dask)
    started = time.perf_counter()
    with progress_bar(False if args.no_progress else None) as progress:
        plan = plan_mission(mission, settings, progress, path_store=store, executor=executor)
    args.output.write_text(plan.model_dump_json(by_alias=True))
    served = sum(len(u.tasks) for u in plan.uavs)
    print(
        f"{args.output}: {served}/{len(mission.tasks)} tasks on {sum(1 for u in plan.uavs if u.tasks)} UAVs, "
        f"makespan {plan.objective.makespan:.1f} s, F {plan.objective.F:.1f}, "
        f"min separation {_separation(plan.min_separation)}, "
        f"planned in {time.perf_counter() - started:.1f} s"
    )
    for u in plan.unassigned:
        print(f"unassigned: {u.task}: {u.reason}", file=sys.stderr)
    for w in plan.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _separation(metres: float | None) -> str:
    return "n/a (at most one UAV airborne)" if metres is None or metres >= 1e8 else f"{metres:.1f} m"
