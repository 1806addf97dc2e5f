"""What every planning command shares: the contract options and turning them into ready inputs."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from gcs.commands.validate import read_text
from planner.context import PlanContext
from planner.model import Mission
from planner.settings import PlannerSettings


def add_planning_options(p: argparse.ArgumentParser) -> None:
    """The options every planning command takes (contract: --path-db, --dask)."""
    p.add_argument("--path-db", type=Path, help="directory of the stage-1 path database (default: user data dir)")
    p.add_argument("--dask", metavar="tcp://HOST:PORT", help="run stage 1 on this Dask scheduler")
    p.add_argument("--config", type=Path, help="planner settings TOML (default: built-in, see configs/planner.toml)")
    p.add_argument("--workers", type=int, help="stage-1 process-pool size (default: one per core)")


@dataclass(frozen=True)
class Planning:
    """A validated mission, the deployment's settings, and what it is planned with: the world validation
    built, the path database and the executor."""

    mission: Mission
    config: PlannerSettings  # the config file's (with --workers), NOT merged: plan_mission applies the mission's
    context: PlanContext

    @cached_property
    def settings(self) -> PlannerSettings:
        """The mission's effective settings, for a command that runs one stage itself (``gcs matrices``).

        ``gcs plan`` passes ``config`` to ``plan_mission``, which merges the mission's block once.
        """
        from planner.settings import merged

        return merged(self.config, self.mission.planner)


def stage1_workers(args: argparse.Namespace, config: PlannerSettings, mission: Mission) -> int:
    """The process-pool size: --workers, else the mission's own ``paths.workers``, else the config file's."""
    if args.workers is not None:
        return int(args.workers)
    own = mission.planner.paths
    return own.workers if "workers" in own.model_fields_set else config.paths.workers


def prepare(args: argparse.Namespace) -> Planning | None:
    """The inputs of a planning command, or None after printing one clear line per problem."""
    from gcs.pathdb import default_directory, open_path_store
    from gcs.planner_config import ConfigError, load_planner_settings
    from gcs.terrain import parse_mission_file
    from planner.parallel import make_executor

    text = read_text(args.mission)
    if text is None:
        return None
    report = parse_mission_file(text, args.mission)
    if not report.ok or report.mission is None:
        for problem in report.errors:
            print(f"error: {problem}", file=sys.stderr)
        print(f"{args.mission}: not planned; fix the problems above (gcs validate lists them)", file=sys.stderr)
        return None
    try:
        config = load_planner_settings(args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    if args.workers is not None:
        if args.workers < 0:
            print("error: --workers must be 0 (one per core) or more", file=sys.stderr)
            return None
        config = config.updated({"paths": {"workers": args.workers}})
    try:
        store = open_path_store(args.path_db or default_directory())
    except OSError as exc:
        print(f"error: --path-db {args.path_db}: {exc}", file=sys.stderr)
        return None
    try:
        executor = make_executor(stage1_workers(args, config, report.mission), args.dask)
    except OSError as exc:
        print(f"error: --dask {args.dask}: cannot reach the scheduler ({exc})", file=sys.stderr)
        return None
    return Planning(report.mission, config, PlanContext(world=report.world, store=store, executor=executor))
