"""``gcs export PLAN.json --mission MISSION.json --format qgc-plan|wpl|geojson|csv -o FILE``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.commands import Subcommands
from gcs.commands.validate import EXIT_INVALID, read_text

if TYPE_CHECKING:
    from gcs.mavlink.builder import BuildOptions
    from planner.model import Mission, Plan


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("export", help="export a plan: QGC .plan, WPL, GeoJSON, CSV")
    p.add_argument("plan", type=Path, help="plan JSON file (from gcs plan)")
    p.add_argument("--mission", type=Path, required=True, help="the mission JSON the plan was made for")
    p.add_argument("--format", choices=("qgc-plan", "wpl", "geojson", "csv"), required=True)
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="file to write; qgc-plan / wpl of a fleet write FILE-<uav>.<ext> per UAV")
    p.add_argument("--uav", help="only this UAV (qgc-plan / wpl)")
    add_build_options(p)
    p.set_defaults(func=run)


def add_build_options(p: argparse.ArgumentParser) -> None:
    """Mission-builder options shared by export and upload."""
    p.add_argument("--chord-tolerance", type=float, default=1.0, help="metres (default 1)")
    p.add_argument("--item-limit", type=int, help="largest mission a vehicle holds (default: PX4 2000, ArduPilot 650)")
    p.add_argument("--thin", action="store_true", help="over the item limit: thin with a larger tolerance")
    p.add_argument("--splines", action="store_true", help="ArduCopter: NAV_SPLINE_WAYPOINT pass-through points")
    p.add_argument("--amsl", action="store_true", help="AMSL altitudes instead of relative to home")


def build_options(args: argparse.Namespace) -> BuildOptions:
    from gcs.mavlink.builder import BuildOptions
    from gcs.mavlink.geodesy import AltitudeFrame

    return BuildOptions(chord_tolerance=args.chord_tolerance, item_limit=args.item_limit, thin_to_fit=args.thin,
                        splines=args.splines,
                        altitude_frame=AltitudeFrame.AMSL if args.amsl else AltitudeFrame.RELATIVE)


def load_plan_and_mission(plan_path: Path, mission_path: Path) -> tuple[Plan, Mission] | None:
    """Read and validate both files; prints the problems and returns None when either is bad."""
    from pydantic import ValidationError

    from gcs.terrain import parse_mission_file
    from planner.model import Plan

    plan_text, mission_text = read_text(plan_path), read_text(mission_path)
    if plan_text is None or mission_text is None:
        return None
    try:
        plan = Plan.model_validate_json(plan_text)
    except ValidationError as exc:
        for err in exc.errors()[:20]:
            where = ".".join(str(p) for p in err["loc"]) or "(root)"
            print(f"error: {plan_path}: {where}: {err['msg']}", file=sys.stderr)
        return None
    report = parse_mission_file(mission_text, mission_path)
    if not report.ok or report.mission is None:
        for problem in report.errors:
            print(f"error: {mission_path}: {problem}", file=sys.stderr)
        return None
    return plan, report.mission


def with_plan_and_mission(command: Callable[[argparse.Namespace, Plan, Mission], int]
                          ) -> Callable[[argparse.Namespace], int]:
    """A command of ``args.plan`` and ``args.mission``, run on them once both are valid (else EXIT_INVALID)."""

    def run(args: argparse.Namespace) -> int:
        loaded = load_plan_and_mission(args.plan, args.mission)
        return EXIT_INVALID if loaded is None else command(args, *loaded)

    return run


@with_plan_and_mission
def run(args: argparse.Namespace, plan: Plan, mission: Mission) -> int:
    from gcs.mavlink.builder import MissionBuildError
    from gcs.mavlink.export import PER_VEHICLE, export_plan

    try:
        options = build_options(args)
        if args.format in PER_VEHICLE:
            uavs = [args.uav] if args.uav else [u.uav for u in plan.uavs if u.trajectory is not None]
            if not uavs:
                print("error: the plan has no trajectories to export", file=sys.stderr)
                return EXIT_INVALID
            for uav in uavs:
                out = args.output if len(uavs) == 1 else args.output.with_name(
                    f"{args.output.stem}-{uav}{args.output.suffix}")
                out.write_text(export_plan(plan, mission, args.format, uav=uav, options=options))
                print(out)
        else:
            args.output.write_text(export_plan(plan, mission, args.format, options=options))
            print(args.output)
    except (MissionBuildError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    return 0
