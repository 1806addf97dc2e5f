"""``gcs plan MISSION.json -o PLAN.json``: all three stages, with a progress bar on a terminal."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gcs.commands import Subcommands
from gcs.commands.planning import Planning, add_planning_options, prepare
from gcs.commands.validate import EXIT_INVALID


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("plan", help="plan a mission: paths, routes, trajectories")
    p.add_argument("mission", type=Path, help="mission JSON file")
    p.add_argument("-o", "--output", type=Path, required=True, help="plan JSON file to write")
    add_planning_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """All three stages: ``plan_mission`` with the config file's settings (the mission's block merged there)."""
    ready = prepare(args)
    return EXIT_INVALID if ready is None else _plan(args, ready)


def _plan(args: argparse.Namespace, ready: Planning) -> int:
    from gcs.console import progress_bar
    from planner.pipeline import plan_mission

    mission = ready.mission
    started = time.perf_counter()
    with progress_bar(False if args.no_progress else None) as progress:
        plan = plan_mission(mission, ready.config, progress, ready.context)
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
