"""``gcs vehicles [--vehicle NAME=URL[,sysid=N][,autopilot=..]] [--config FILE] [--wait S] [--json]``.

Opens the configured vehicles' links (the service's settings) plus any given here, listens for
``--wait`` seconds and prints each vehicle's state from its own messages: connected / lost,
autopilot and version, armed, mode, GPS fix, home, position, battery, mission item.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.commands import Subcommands

if TYPE_CHECKING:
    from gcs.settings import ConfiguredVehicle


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("vehicles", help="the vehicles' live state from their own messages")
    p.add_argument("--vehicle", action="append", default=[], metavar="NAME=URL[,sysid=N][,autopilot=px4|ardupilot]",
                   help="a vehicle to open besides the configured ones")
    p.add_argument("--config", type=Path, default=None, help="the service's TOML settings (its vehicles)")
    p.add_argument("--wait", type=float, default=3.0, help="seconds to listen before printing (default 3)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def parse_named(spec: str) -> tuple[str, ConfiguredVehicle]:
    """``NAME=URL[,sysid=N][,autopilot=px4|ardupilot]`` -> (name, ConfiguredVehicle)."""
    from gcs.settings import ConfiguredVehicle

    if "=" not in spec:
        raise ValueError(f"--vehicle {spec!r}: expected NAME=URL")
    name, rest = spec.split("=", 1)
    url, *opts = rest.split(",")
    fields: dict[str, str | int] = {"url": url}
    for opt in opts:
        key, _, value = opt.partition("=")
        if key == "sysid" and value.isdigit():
            fields["system_id"] = int(value)
        elif key == "autopilot" and value in ("px4", "ardupilot"):
            fields["autopilot"] = value
        else:
            raise ValueError(f"--vehicle {spec!r}: bad option {opt!r} (sysid=N, autopilot=px4|ardupilot)")
    return name, ConfiguredVehicle.model_validate(fields)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from gcs.settings import load_settings
    from gcs.vehicles.hub import VehicleHub

    try:
        settings = load_settings(args.config)
        vehicles = {**settings.vehicles, **dict(parse_named(s) for s in args.vehicle)}
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not vehicles:
        print("no vehicles: configure some ([vehicles] in the settings) or give --vehicle NAME=URL", file=sys.stderr)
        return 2
    hub = VehicleHub(vehicles, settings.security.signing_keys, settings.flights.lost_after)
    hub.start()
    try:
        time.sleep(args.wait)
        rows = [hub.describe(n) for n in hub.names()]
    finally:
        hub.stop()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    table = Table(title="vehicles")
    for col in ("name", "url", "sysid", "status", "autopilot", "version", "armed", "mode", "gps", "battery %",
                "home", "position", "item"):
        table.add_column(col)
    for r in rows:
        s = r["state"]
        pos = s["position"]
        table.add_row(r["name"], r["url"], str(r["system_id"]), r["status"], r["autopilot"] or "", s["version"] or "",
                      str(s["armed"]), s["mode"] or "", str(s["gps_fix"]), str(s["battery_remaining"]),
                      "" if s["home"] is None else f"{s['home'][0]:.6f}, {s['home'][1]:.6f}",
                      "" if pos is None else f"{pos['lat']:.6f}, {pos['lon']:.6f}, {pos['relative_alt']:.1f} m",
                      str(s["mission_seq"]))
    Console(width=None if sys.stdout.isatty() else 220).print(table)
    return 0 if all(r["status"] == "connected" for r in rows) else 1
