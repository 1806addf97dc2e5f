"""``gcs upload PLAN.json --mission MISSION.json --vehicle uav1=udpin://127.0.0.1:14540 ...``.

Uploads mission, fence and rally to every vehicle at once, reads each back and compares; prints a
per-vehicle table and exits 0 only when every vehicle verified.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.commands import Subcommands
from gcs.commands.export import add_build_options, build_options, load_plan_and_mission
from gcs.commands.validate import EXIT_INVALID

if TYPE_CHECKING:
    from gcs.mavlink.protocol import LinkTiming
    from gcs.mavlink.upload import UploadOptions, UploadResult, VehicleLink
    from planner.model import Mission, Plan

EXIT_NOT_VERIFIED = 1


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("upload", help="upload a plan to vehicles and verify it")
    p.add_argument("plan", type=Path, help="plan JSON file")
    p.add_argument("--mission", type=Path, required=True, help="the mission JSON the plan was made for")
    p.add_argument("--vehicle", action="append", default=[], metavar="UAV=URL[,sysid=N][,autopilot=px4|ardupilot]"
                   "[,backend=pymavlink|mavsdk][,key=HEX]", required=True,
                   help="one vehicle: UAV id, connection URL (udpin:// udpout:// tcpout:// serial://) and options")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink", help="default backend")
    p.add_argument("--timeout", type=float, default=1.5, help="protocol timeout, s (default 1.5)")
    p.add_argument("--item-timeout", type=float, default=0.25, help="per-item timeout, s (default 0.25)")
    p.add_argument("--retries", type=int, default=5, help="retries per step (default 5)")
    p.add_argument("--connect-timeout", type=float, default=15.0, help="seconds to wait for a heartbeat")
    p.add_argument("--no-fence", action="store_true", help="do not upload the geofence")
    p.add_argument("--no-rally", action="store_true", help="do not upload the rally point")
    p.add_argument("--home-limit", type=float, default=20.0, metavar="METRES",
                   help="refuse a vehicle whose home (HOME_POSITION) is farther than this from the plan's depot, "
                        "before writing anything (default 20; 0: do not check)")
    add_build_options(p)
    p.add_argument("--home-alt-limit", type=float, default=10.0, metavar="METRES",
                   help="with relative altitudes, refuse a vehicle whose home altitude differs from the depot's by "
                        "more (default 10; 0 = unchecked)")
    p.set_defaults(func=run)


def parse_vehicle(spec: str, default_backend: str, timing: LinkTiming, system_id: int) -> tuple[str, VehicleLink]:
    """``uav1=udpin://127.0.0.1:14540,sysid=2,autopilot=px4,backend=mavsdk,key=<64 hex>``."""
    from gcs.mavlink.transport import parse_url
    from gcs.mavlink.upload import VehicleLink

    if "=" not in spec:
        raise ValueError(f"--vehicle {spec!r}: expected UAV=URL")
    uav, rest = spec.split("=", 1)
    url, *opts = rest.split(",")
    parse_url(url)
    backend, autopilot, key = default_backend, None, None
    for opt in opts:
        name, sep, value = opt.partition("=")
        if not sep:
            raise ValueError(f"--vehicle {spec!r}: option {opt!r} is not KEY=VALUE")
        if name == "sysid":
            if not value.isdigit() or not 1 <= int(value) <= 255:
                raise ValueError(f"--vehicle {spec!r}: sysid must be 1..255")
            system_id = int(value)
        elif name in ("autopilot", "backend"):
            allowed = ("px4", "ardupilot") if name == "autopilot" else ("pymavlink", "mavsdk")
            if value not in allowed:
                raise ValueError(f"--vehicle {spec!r}: {name} must be {' or '.join(allowed)}")
            autopilot, backend = (value, backend) if name == "autopilot" else (autopilot, value)
        elif name == "key":
            key = _signing_key(spec, value)
        else:
            raise ValueError(f"--vehicle {spec!r}: unknown option {name!r}")
    return uav, VehicleLink(url, autopilot=autopilot, backend=backend, system_id=system_id,  # type: ignore[arg-type]
                            signing_key=key, timing=timing)  # (the literals were checked above)


def _signing_key(spec: str, value: str) -> bytes:
    try:
        key = bytes.fromhex(value)
    except ValueError:
        raise ValueError(f"--vehicle {spec!r}: key must be 64 hex digits") from None
    if len(key) != 32:
        raise ValueError(f"--vehicle {spec!r}: key must be 32 bytes (64 hex digits)")
    return key


def _inputs(args: argparse.Namespace) -> tuple[Plan, Mission, dict[str, VehicleLink], UploadOptions] | None:
    """The plan, its mission, the vehicles and the options, or None after printing what is wrong."""
    from gcs.mavlink.protocol import LinkTiming
    from gcs.mavlink.upload import UploadOptions

    loaded = load_plan_and_mission(args.plan, args.mission)
    if loaded is None:
        return None
    try:
        timing = LinkTiming(args.timeout, args.item_timeout, args.retries)
        vehicles = dict(parse_vehicle(spec, args.backend, timing, k + 1) for k, spec in enumerate(args.vehicle))
        options = UploadOptions(build=build_options(args), fence=not args.no_fence, rally=not args.no_rally,
                                connect_timeout=args.connect_timeout, cancel=threading.Event(),
                                home_limit=args.home_limit if args.home_limit > 0 else None,
                                home_alt_limit=args.home_alt_limit if args.home_alt_limit > 0 else None)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    known = {u.uav for u in loaded[0].uavs}
    unknown = [u for u in vehicles if u not in known]
    if unknown:
        print(f"error: --vehicle {', '.join(unknown)}: not in the plan (plan has {', '.join(sorted(known))})",
              file=sys.stderr)
        return None
    return loaded[0], loaded[1], vehicles, options


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from gcs.mavlink.upload import VehicleProgress, upload_fleet

    inputs = _inputs(args)
    if inputs is None:
        return EXIT_INVALID
    plan, mission, vehicles, options = inputs
    console = Console(stderr=True)

    def progress(uav: str, p: VehicleProgress) -> None:
        if p.phase in ("connecting", "verified") or (p.total and p.done == p.total):
            console.log(f"{uav}: {p.phase} {p.done}/{p.total}" if p.total else f"{uav}: {p.phase}")

    try:
        results = upload_fleet(plan, mission, vehicles, options, progress)
    except KeyboardInterrupt:
        assert options.cancel is not None
        options.cancel.set()
        raise
    _print_table(results, vehicles)
    print(options.build.altitude_frame.describe(mission.origin.alt + mission.depot.position[2]))
    for uav, r in results.items():
        _print_details(uav, r)
    return 0 if results and all(r.ok for r in results.values()) else EXIT_NOT_VERIFIED


def _print_table(results: dict[str, UploadResult], vehicles: dict[str, VehicleLink]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="upload")
    for col in ("vehicle", "url", "state", "mission", "fence", "rally", "sent", "verified", "planned s",
                "predicted s", "time s", "error"):
        table.add_column(col)
    for uav, r in results.items():
        planned = sum(leg.planned for leg in r.legs)
        predicted = sum(leg.predicted for leg in r.legs)
        table.add_row(uav, vehicles[uav].url, r.state.value, str(r.mission_items), str(r.fence_items),
                      str(r.rally_items), str(r.items_sent), str(r.items_verified), f"{planned:.1f}",
                      f"{predicted:.1f}", f"{r.seconds:.2f}", r.error or "")
    Console(width=None if sys.stdout.isatty() else 200).print(table)


def _print_details(uav: str, r: UploadResult) -> None:
    """Legs, fence decisions, notes and every part's result of one vehicle, a line each."""
    for leg in r.legs:
        print(f"{uav}: leg {leg.from_} -> {leg.to}: planned {leg.planned:.1f} s, predicted {leg.predicted:.1f} s"
              f" (hold {leg.hold:g} s)")
    for d in r.fence_decisions:
        print(f"{uav}: obstacle {d.obstacle}: {'fenced' if d.fenced else 'not fenced'}: {d.reason}")
    for note in r.notes:
        print(f"{uav}: {note}")
    for part, state in r.parts.items():
        print(f"{uav}: {part}: {state}")
    if r.home_distance is not None:
        print(f"{uav}: vehicle home {r.home_distance:.1f} m from the plan's depot")
    if r.ceiling is not None:
        state = "written and confirmed" if r.ceiling_verified else (r.ceiling_error or "not written")
        print(f"{uav}: fence ceiling {r.ceiling[0]} = {r.ceiling[1]:g} m: {state}")
