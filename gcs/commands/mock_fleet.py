"""``gcs mock-fleet --count N --autopilot px4|ardupilot``: mock vehicles to upload to and fly, until Ctrl-C.

``gcs mock-fleet --sitl ardupilot|px4 --count N``: the real autopilots instead (SITL builds from
``ARDUPILOT_SITL`` / ``PX4_SITL``, through ``sitl_mocks.sitl``), each at the given home with its own
system id and working folder; it prints their connection URLs and stops every process on Ctrl-C.
PX4 binds all interfaces, so it only starts inside a private network namespace (``unshare --net``)
that the GCS shares.
"""

from __future__ import annotations

import argparse
import time

from gcs.commands import Subcommands


def register(sub: Subcommands) -> None:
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
    p.add_argument("--sitl", choices=("ardupilot", "px4"),
                   help="real SITL vehicles instead of mocks (ARDUPILOT_SITL / PX4_SITL builds); --speedup applies")
    p.add_argument("--first-instance", type=int, default=1, help="--sitl: SITL instance of the first vehicle "
                   "(system id = instance + 1; default 1)")
    p.add_argument("--sitl-port", type=int, default=14600,
                   help="--sitl ardupilot: vehicle i sends to 127.0.0.1:PORT+4i (default 14600)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    if args.sitl:
        return run_sitl(args)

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


def run_sitl(args: argparse.Namespace) -> int:
    """Real SITL vehicles until Ctrl-C / SIGTERM (or ``--duration``); every process stopped by its PID."""
    import signal
    import sys

    from sitl_mocks.sitl import SitlError, SitlFleet, SitlUnavailable

    def interrupted(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupted)
    speedup = args.speedup if args.speedup > 0 else 1.0
    try:
        fleet = SitlFleet(args.count, args.sitl, home=tuple(args.home), first_instance=args.first_instance,
                          base_port=args.sitl_port, speedup=speedup)
        print(f"starting {args.count} {args.sitl} SITL vehicle(s) at {speedup:g}x ...", file=sys.stderr, flush=True)
        with fleet:
            for v in fleet.vehicles:
                print(f"vehicle sysid={v.system_id} {args.sitl} SITL instance {v.instance} (pid {v.pid}): "
                      f"connect the GCS with {v.url}", flush=True)
            started = time.monotonic()
            try:
                while args.duration is None or time.monotonic() - started < args.duration:
                    dead = [v for v in fleet.vehicles if v.process is not None and v.process.poll() is not None]
                    if dead:
                        print(f"error: SITL instance {dead[0].instance} exited (see {dead[0].workdir})",
                              file=sys.stderr)
                        fleet.failed = True
                        return 1
                    time.sleep(0.2)
            except KeyboardInterrupt:
                pass
        print("stopped", file=sys.stderr)
        return 0
    except (SitlUnavailable, SitlError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)
