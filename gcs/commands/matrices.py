"""``gcs matrices``: stage 1 only. Writes the fleet instance (per-UAV eq. 9 matrices) and the paths file."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gcs.commands import Subcommands
from gcs.commands.planning import add_planning_options, prepare
from gcs.commands.validate import EXIT_INVALID


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "matrices", help="stage 1: certified pairwise paths and per-UAV travel-time matrices"
    )
    p.add_argument("mission", type=Path, help="mission JSON file ('-' for standard input)")
    p.add_argument("-o", "--output", type=Path, required=True, help="fleet instance JSON file to write")
    p.add_argument("--paths", type=Path, help="also write the paths file (the raw certified geometry)")
    p.add_argument("--engine", choices=["roadmap", "paper"], help="path engine (default: the settings', 'roadmap')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_planning_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gcs.console import progress_bar
    from planner.paths.matrix import build_pairwise_paths, to_paths_file

    ready = prepare(args)
    if ready is None:
        return EXIT_INVALID
    mission, settings = ready.mission, ready.settings
    if args.engine:
        settings = settings.updated({"paths": {"engine": args.engine}})
    started = time.perf_counter()
    with progress_bar(False if args.no_progress else None) as progress:
        pairwise = build_pairwise_paths(mission, settings.paths, progress, ready.context, seed=settings.seed)
    args.output.write_text(pairwise.instance.model_dump_json(by_alias=True, exclude_none=True))
    if args.paths is not None:
        args.paths.write_text(to_paths_file(pairwise, mission).model_dump_json(by_alias=True))
    n = len(mission.tasks) + 1
    forbidden = len(pairwise.reasons)
    classes = len(set(pairwise.geometry_class))
    t = pairwise.timings
    print(
        f"{args.output}: {len(mission.fleet)} matrices of {n} x {n}, {classes} geometry class(es), "
        f"{len(pairwise.paths)} certified paths, {forbidden} forbidden pairs, "
        f"{time.perf_counter() - started:.1f} s (roadmap {t.get('roadmap', 0):.1f} s, "
        f"refinement {t.get('refinement', 0):.1f} worker-s, certification {t.get('certification', 0):.1f} worker-s)"
    )
    if pairwise.instance.reasons:
        for pair, why in list(pairwise.instance.reasons.items())[:10]:
            print(f"forbidden: {pair}: {why}", file=sys.stderr)
    return 0
