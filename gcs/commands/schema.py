"""``gcs schema``: print the JSON Schema of the mission format (or of a stage file)."""

from __future__ import annotations

import argparse
import json

from pydantic import BaseModel

from gcs.commands import Subcommands
from planner.model import FleetInstance, Mission, Plan, Routes

_MODELS: dict[str, type[BaseModel]] = {"mission": Mission, "instance": FleetInstance, "routes": Routes, "plan": Plan}


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("schema", help="print the JSON Schema of the mission format")
    p.add_argument("--kind", choices=sorted(_MODELS), default="mission", help="which format (default: mission)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print(json.dumps(_MODELS[args.kind].model_json_schema(by_alias=True), indent=2))
    return 0
