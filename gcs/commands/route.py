"""``gcs route INSTANCE.json -o ROUTES.json``: stage 2 alone, on any valid fleet instance file."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pydantic import ValidationError

from gcs.commands import Subcommands
from gcs.commands.validate import EXIT_INVALID
from gcs.console import progress_bar
from planner.fleet import InstanceError, routing_method_names, solve_routes
from planner.model import FleetInstance
from planner.paths.travel import FleetProblem
from planner.validation import format_path


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "route", help="assign and route the tasks of a fleet instance (stage 2 only)"
    )
    p.add_argument("instance", type=Path, help="fleet instance JSON ('-' for standard input)")
    p.add_argument("-o", "--output", type=Path, help="routes JSON to write (default: standard output)")
    p.add_argument(
        "--method",
        choices=[*routing_method_names(), "full"],
        default="default",
        help="'default' (anytime search), the paper's 'paper-full' (alias 'full'), or a Table 1 baseline",
    )
    p.add_argument("--time-limit", type=float, default=None, metavar="S", help="seconds of 'default' search")
    p.add_argument("--seed", type=int, default=1, help="random seed (same seed, same routes)")
    p.set_defaults(func=run)


def load_instance(path: Path) -> tuple[FleetInstance | None, list[str]]:
    """The instance in ``path``, or the list of problems, each naming the field."""
    try:
        raw = sys.stdin.buffer.read() if str(path) == "-" else path.read_bytes()
    except OSError as exc:
        return None, [f"cannot read {path}: {exc.strerror}"]
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        return None, [f"{path} is not JSON: {exc}"]
    if not isinstance(data, dict):
        return None, [f"{path}: a fleet instance must be a JSON object, got {type(data).__name__}"]
    try:
        return FleetInstance.model_validate(data), []
    except ValidationError as exc:
        problems = []
        for err in exc.errors(include_url=False):
            where = format_path(err["loc"]) or "instance"
            msg = str(err["msg"]).removeprefix("Value error, ")
            problems.append(f"{where}: {msg}")
        return None, problems


def run(args: argparse.Namespace) -> int:
    instance, problems = load_instance(args.instance)
    if args.time_limit is not None and not args.time_limit > 0:
        problems.append(f"--time-limit: must be a positive number of seconds (got {args.time_limit})")
    if args.seed < 0:
        problems.append(f"--seed: must be >= 0 (got {args.seed})")
    if instance is None or problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        return EXIT_INVALID
    try:
        with progress_bar() as progress:
            problem = FleetProblem.from_instance(instance)  # the file's instance as stage 2's arrays, once
            routes = solve_routes(problem, args.method, seed=args.seed, time_limit=args.time_limit, progress=progress)
    except InstanceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    text = routes.model_dump_json(indent=2)
    if args.output is None:
        print(text)
    else:
        args.output.write_text(text + "\n")
    o = routes.objective
    print(
        f"{routes.method}: F = {o.F:.2f}, makespan = {o.makespan:.2f} s, total cost = {o.total_cost:.2f} s, "
        f"imbalance CV = {o.imbalance_cv:.3f}, {len(routes.unassigned)} unassigned, {routes.runtime_s:.2f} s",
        file=sys.stderr,
    )
    for u in routes.unassigned:
        print(f"warning: task {u.task} unassigned: {u.reason}", file=sys.stderr)
    return 0
