"""The ``gcs`` command: one sub-command a module under ``gcs/commands/``.

Each module exposes ``register(subparsers)``; a module that adds a sub-command sets
``func=handler`` on its parser, where ``handler(args) -> int`` returns the exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# (module under gcs.commands, in help order). A module missing here is simply not offered.
COMMANDS = (
    "schema",
    "validate",
    "scenario",
    "plan",
    "matrices",
    "route",
    "export",
    "import_",
    "upload",
    "vehicles",
    "fly",
    "mock_fleet",
    "serve",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcs", description="Multi-UAV mission planner and MAVLink ground control."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"gcs.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"gcs.commands.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
