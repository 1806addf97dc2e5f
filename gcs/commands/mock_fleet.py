"""``gcs mock-fleet --count N --autopilot px4|ardupilot``: mock vehicles to upload to and fly, until Ctrl-C."""

from __future__ import annotations

import argparse
import time
from typing import Any


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser("mock-fleet", help="run mock MAVLink vehicles (sitl_mocks)")
    p.add_argument("--count", type=int, default=3, help="number of vehicles (default 3)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--base-port", type=int, default=14540,
                   help="vehicle i sends to 127.0.0.1:BASE+i like PX4 SITL (GCS: udpin://127.0.0.1:BASE+i); "
                        "0: vehicles listen on free ports (GCS: udpout://)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated time runs this many times faster")
    p.add_argument("--loss", type=float, default=0.0, help="per-message loss, percent")
    p.add_argument("--duplicate", type=float, default=0.0, help="per-message duplication, percent")
    p.add_argument("--reorder", type=float, default=0.0, help="per-message reordering, percent")
    p.add_argument("--delay", type=float, default=0.0, help="added latency, ms")
    p.add_argument("--jitter", type=float, default=0.0, help="extra random latency 0..J ms")
    p.add_argument("--item-limit", type=int, help="refuse plans with more items (NO_SPACE)")
    p.add_argument("--nack", action="append", default=[], metavar="SEQ=CODE",
                   help="answer upload item SEQ with MAV_MISSION_RESULT CODE")
    p.add_argument("--drop-at-item", type=int, help="drop the connection when this upload item arrives")
    p.add_argument("--reboot-at-item", type=int, help="reboot when this upload item arrives")
    p.add_argument("--home", type=float, nargs=3, metavar=("LAT", "LON", "ALT"),
                   default=(47.397742, 8.545594, 488.0), help="home position (default: the example origin)")
    p.add_argument("--duration", type=float, help="stop after this many wall seconds (default: until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from sitl_mocks.faults import Faults
    from sitl_mocks.fleet import MockFleet

    try:
        nacks = {int(s.split("=")[0]): int(s.split("=")[1]) for s in args.nack}
        faults = Faults(loss=args.loss / 100, duplicate=args.duplicate / 100, reorder=args.reorder / 100,
                        delay=args.delay / 1000, jitter=args.jitter / 1000, item_limit=args.item_limit,
                        nack_items=nacks, drop_at_item=args.drop_at_item, reboot_at_item=args.reboot_at_item)
        fleet = MockFleet(args.count, args.autopilot, base_port=args.base_port, speedup=args.speedup,
                          faults=faults, home=tuple(args.home), gcs_listens=args.base_port != 0)
    except (ValueError, IndexError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with fleet:
        for sysid, url in zip(fleet.system_ids, fleet.urls, strict=True):
            print(f"vehicle sysid={sysid} {args.autopilot}: connect the GCS with {url}", flush=True)
        started = time.monotonic()
        try:
            while args.duration is None or time.monotonic() - started < args.duration:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    return 0
