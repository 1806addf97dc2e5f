"""``gcs validate MISSION.json``: every problem of a mission at once, by JSON path; exit 2 if any."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcs.commands import Subcommands
from gcs.terrain import parse_mission_file

EXIT_INVALID = 2


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("validate", help="check a mission file and list every problem")
    p.add_argument("mission", type=Path, help="mission JSON file ('-' for standard input)")
    p.add_argument("--resolved", type=Path, metavar="OUT.json",
                   help="also write the mission with its files read in (the DEM as terrain.grid), e.g. for "
                        "the service or an upload, which read no files")
    p.set_defaults(func=run)


def read_text(path: Path) -> bytes | None:
    """The file's bytes, or None after printing one clear line."""
    try:
        return sys.stdin.buffer.read() if str(path) == "-" else path.read_bytes()
    except OSError as exc:
        print(f"error: cannot read {path}: {exc.strerror}", file=sys.stderr)
        return None


def run(args: argparse.Namespace) -> int:
    text = read_text(args.mission)
    if text is None:
        return EXIT_INVALID
    report = parse_mission_file(text, args.mission)
    for problem in report.problems:
        print(f"{problem.severity}: {problem}", file=sys.stderr if problem.severity == "error" else sys.stdout)
    if not report.ok:
        print(f"{args.mission}: {len(report.errors)} problem(s); the mission is not valid", file=sys.stderr)
        return EXIT_INVALID
    m = report.mission
    assert m is not None
    if args.resolved is not None:
        from gcs.commands.scenario import compact_json

        args.resolved.write_text(compact_json(report.resolved if report.resolved is not None else json.loads(text)))
        print(f"wrote {args.resolved}", file=sys.stderr)
    print(f"{args.mission}: valid ({len(m.tasks)} tasks, {len(m.fleet)} UAVs, {len(m.obstacles)} obstacles)")
    return 0
