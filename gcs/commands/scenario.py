"""``gcs scenario --preset NAME --seed K -o FILE``: write a seeded paper-like mission."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from pydantic.main import IncEx

from gcs.commands import Subcommands
from planner.model import Origin
from planner.scenarios import PRESETS, SCENARIO_ORIGIN, generate, preset_of


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("scenario", help="generate a seeded paper-like mission")
    p.add_argument(
        "--preset", type=_preset, required=True, help=f"{', '.join(PRESETS)}, or paper-N-M for any size"
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--origin", type=_origin, default=None, metavar="LAT,LON,ALT",
                   help="where on Earth the synthetic city lies (written into the mission; default "
                        f"{SCENARIO_ORIGIN.lat},{SCENARIO_ORIGIN.lon},{SCENARIO_ORIGIN.alt:g})")
    p.add_argument("-o", "--output", type=Path, help="output file (default: standard output)")
    p.set_defaults(func=run)


def _preset(name: str) -> str:
    try:
        preset_of(name)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return name


# Geographic-input fields a generated mission does not use (kept out so its bytes stay as they were).
_UNUSED: dict[str, IncEx | bool] = {
    "altitude_reference": True, "geojson": True, "geojson_settings": True, "depot": {"geo"},
    "tasks": {"__all__": {"geo"}}}


def _origin(text: str) -> Origin:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
        return Origin(lat=lat, lon=lon, alt=alt)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--origin is LAT,LON,ALT in degrees and metres AMSL ({exc})") from None


def mission_json(preset: str, seed: int, origin: Origin | None = None) -> str:
    """The canonical JSON text of a generated mission (stable bytes for a preset, seed and origin)."""
    mission = generate(preset, seed, origin or SCENARIO_ORIGIN)
    data = mission.model_dump(mode="json", by_alias=True, exclude_defaults=False, exclude=_UNUSED)
    return compact_json(data)


def compact_json(data: object) -> str:
    """Indented JSON with arrays of numbers kept on one line, so missions stay readable."""
    text = json.dumps(data, indent=2)
    return _NUMBERS.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text) + "\n"


_NUMBERS = re.compile(r"\[\s+([-+\d.eE,\s]+?)\s+\]")


def run(args: argparse.Namespace) -> int:
    text = mission_json(args.preset, args.seed, args.origin)
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        print(f"wrote {args.output} ({args.preset}, seed {args.seed})", file=sys.stderr)
    return 0
