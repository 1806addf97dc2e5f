"""Upload + verify time on the real autopilots: ArduCopter and PX4 SITL, 20 / 100 / 500 mission items.

Each figure is the median of ``--repeats`` verified uploads to one SITL vehicle over loopback UDP (the
GCS link of ``gcs.mavlink``: MISSION_COUNT ... MISSION_ACK, then the full read-back and the comparison
under the autopilot's rules), alternating two different missions so every upload changes what the
vehicle holds. The SITL runs at ``--speedup`` (default 1: real time, what a vehicle on the bench does;
the autopilots pace their item requests on their own clocks). PX4 needs a private network namespace:
outside one this script runs its PX4 half in a child under ``unshare --net``.
Writes docs/bench/sitl_upload.md (+ .json). Needs ARDUPILOT_SITL / PX4_SITL.

    .venv/bin/python -m bench.sitl_upload [--quick] [--speedup 1] [--autopilot ardupilot|px4]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.common import machine
from bench.upload import timed_uploads
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.upload import PymavlinkBackend, VehicleLink
from sitl_mocks.sitl import DEFAULT_HOME, SitlFleet, SitlUnavailable, in_private_netns, sitl_build

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "bench"
SIZES = (20, 100, 500)


def items_of(n: int, k: int, home: tuple[float, float, float]) -> list[MissionItem]:
    """``n`` waypoints 10 m apart north of home, 20 m up (variant ``k`` shifted 1 m east)."""
    lat0, lon0 = round(home[0] * 1e7), round(home[1] * 1e7)
    return [MissionItem(seq=s, frame=6, command=16, param1=float(s % 3), x=lat0 + 900 * s, y=lon0 + 130 * k,
                        z=20.0 + 0.1 * (s % 50)) for s in range(n)]


def measure(autopilot: Any, speedup: float, repeats: int) -> dict[str, Any]:
    timing = LinkTiming()  # the mission protocol's recommended 1.5 s / 0.25 s / 5 retries
    rows: list[dict[str, Any]] = []
    with SitlFleet(1, autopilot, home=DEFAULT_HOME, speedup=speedup, first_instance=1, base_port=14640,
                   ready_timeout=180.0) as fleet:
        v = fleet.vehicles[0]
        link = VehicleLink(fleet.urls[0], autopilot, system_id=fleet.system_ids[0], timing=timing)
        backend = PymavlinkBackend(link, threading.Event())
        backend.connect(30.0)
        try:
            for n in SIZES:
                lists = (items_of(n, k % 2, v.home or DEFAULT_HOME) for k in range(repeats))
                rows.append({"items": n, "repeats": repeats, **timed_uploads(backend, lists, autopilot)})
                print(f"{autopilot} {n} items: {rows[-1]}", flush=True)
        finally:
            backend.close()
    return {"autopilot": autopilot, "speedup": speedup, "rows": rows}


def measure_px4_in_netns(args: argparse.Namespace) -> dict[str, Any]:
    """Run the PX4 half in a child inside a private network namespace (PX4 binds every interface)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "px4.json"
        cmd = [sys.executable, "-m", "bench.sitl_upload", "--autopilot", "px4", "--json", str(out),
               "--speedup", f"{args.speedup:g}", "--repeats", str(args.repeats)]
        unshare = shutil.which("unshare")
        if unshare is None:
            raise SitlUnavailable("no unshare(1) for PX4's private network namespace")
        rc = subprocess.call([unshare, "--net", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *cmd], cwd=ROOT)
        if rc != 0 or not out.exists():
            raise SitlUnavailable(f"the PX4 run under unshare --net failed (exit {rc})")
        result: dict[str, Any] = json.loads(out.read_text())
        return result


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def report(results: list[dict[str, Any]], skipped: dict[str, str], command: str) -> str:
    lines = [
        "# Upload + verify on the real autopilots (SITL)",
        "",
        f"- command: `{command}`",
        f"- machine: {machine()}",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        "- builds: ArduCopter 4.7.0-dev (git 2598e9d4b2e7) SITL, PX4 v1.16.0 SITL (SIH), from ARDUPILOT_SITL / "
        "PX4_SITL",
        "- what: one vehicle over loopback UDP, the protocol's recommended timing (1.5 s / 0.25 s / 5 retries); "
        "upload = MISSION_COUNT to the final MISSION_ACK, verify = the whole read-back and the item-by-item "
        "comparison; median of the verified runs. The vehicle paces the transfer: ArduCopter requests each "
        "item in its main loop, PX4 answers from its mavlink thread.",
        "",
        "| autopilot | SITL speed-up | items | verified | upload s | verify s | upload + verify s | ms per item |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        for r in res["rows"]:
            per = None if r["total_s"] is None else 1000 * r["total_s"] / r["items"]
            lines.append(f"| {res['autopilot']} | {res['speedup']:g}x | {r['items']} | {r['verified']}/{r['repeats']} "
                         f"| {_fmt(r['upload_s'])} | {_fmt(r['verify_s'])} | {_fmt(r['total_s'])} | "
                         f"{'-' if per is None else f'{per:.1f}'} |")
    for ap, why in skipped.items():
        lines.append(f"\n{ap}: not measured: {why}")
    failures = [(res["autopilot"], r["items"], f) for res in results for r in res["rows"] for f in r["failed"]]
    if failures:
        lines += ["", "Failed runs (not in the medians):", ""]
        lines += [f"- {ap} {n} items: {f}" for ap, n, f in failures]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="2 runs per size instead of 5")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--autopilot", choices=("ardupilot", "px4"), help="only this one (and write --json)")
    ap.add_argument("--json", type=Path, help="with --autopilot: write the raw result here, no report")
    args = ap.parse_args(argv)
    args.repeats = args.repeats or (2 if args.quick else 5)
    if args.autopilot and args.json:
        args.json.write_text(json.dumps(measure(args.autopilot, args.speedup, args.repeats)))
        return 0
    results: list[dict[str, Any]] = []
    skipped: dict[str, str] = {}
    for autopilot in (args.autopilot,) if args.autopilot else ("ardupilot", "px4"):
        try:
            sitl_build(autopilot)
            if autopilot == "px4" and not in_private_netns():
                results.append(measure_px4_in_netns(args))
            else:
                results.append(measure(autopilot, args.speedup, args.repeats))
        except SitlUnavailable as exc:
            skipped[autopilot] = str(exc)
            print(f"*** {autopilot}: NOT MEASURED: {exc}", file=sys.stderr)
    command = "python -m bench.sitl_upload " + " ".join(argv if argv is not None else sys.argv[1:])
    OUT.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (OUT / f"sitl_upload{suffix}.json").write_text(json.dumps({"results": results, "skipped": skipped}, indent=2))
    (OUT / f"sitl_upload{suffix}.md").write_text(report(results, skipped, command.strip()))
    print(report(results, skipped, command.strip()))
    return 0 if results and not skipped else 1


if __name__ == "__main__":
    raise SystemExit(main())
