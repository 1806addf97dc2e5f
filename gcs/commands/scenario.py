"""``gcs scenario --preset NAME --seed K -o FILE``: write a seeded paper-like mission."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

from planner.scenarios import PRESETS, generate, preset_of


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser("scenario", help="generate a seeded paper-like mission")
    p.add_argument(
        "--preset", type=_preset, required=True, help=f"{', '.join(PRESETS)}, or paper-N-M for any size"
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("-o", "--output", type=Path, help="output file (default: standard output)")
    p.set_defaults(func=run)


def _preset(name: str) -> str:
    try:
        preset_of(name)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return name


def mission_json(preset: str, seed: int) -> str:
    """The canonical JSON text of a generated mission (stable bytes for a preset and seed)."""
    data = generate(preset, seed).model_dump(mode="json", by_alias=True, exclude_defaults=False)
    return compact_json(data)


def compact_json(data: object) -> str:
    """Indented JSON with arrays of numbers kept on one line, so missions stay readable."""
    text = json.dumps(data, indent=2)
    return _NUMBERS.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text) + "\n"


_NUMBERS = re.compile(r"\[\s+([-+\d.eE,\s]+?)\s+\]")


def run(args: argparse.Namespace) -> int:
    text = mission_json(args.preset, args.seed)
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        print(f"wrote {args.output} ({args.preset}, seed {args.seed})", file=sys.stderr)
    return 0
