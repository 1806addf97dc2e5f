"""Upload + verify time over loopback UDP to mock vehicles: 100 / 500 / 1000 items, clean and at 10 % loss,
and a plan uploaded to 24 vehicles at once.

Every figure is a full verified upload (MISSION_COUNT ... ACK, then the read-back and the comparison),
through the real UDP sockets of ``gcs.mavlink.transport``. Ratios are against the clean single-vehicle
run of the same process. Writes docs/bench/upload.md (+ .json).

    .venv/bin/python -m bench.upload [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.common import machine, publish
from gcs.mavlink.items import Autopilot, MissionItem, MissionType
from gcs.mavlink.protocol import LinkTiming, MissionProtocolError
from gcs.mavlink.upload import PymavlinkBackend, UploadOptions, upload_fleet, verify
from planner.model import Mission
from sitl_mocks.faults import Faults
from sitl_mocks.fleet import MockFleet
from tests.support.links import vehicle_links
from tests.support.plans import home_of, straight_plan

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench"
SPEC = LinkTiming()  # 1.5 s / 0.25 s / 5 retries, the mission protocol's recommendation
LOOPBACK = LinkTiming(timeout=0.2, item_timeout=0.02, retries=12)  # tuned for a sub-millisecond link


def items_of(n: int, k: int = 0) -> list[MissionItem]:
    return [
        MissionItem(
            seq=s, frame=6, command=16, param1=float(s % 3), x=473977420 + 90 * s + k, y=85455940 - k, z=20.0 + 0.1 * s
        )
        for s in range(n)
    ]


def timed_uploads(backend: PymavlinkBackend, item_lists: Iterable[list[MissionItem]], autopilot: Autopilot
                  ) -> dict[str, Any]:
    """Median upload / verify / total seconds of the verified uploads of each item list, the failures named."""
    up_s: list[float] = []
    ver_s: list[float] = []
    failed: list[str] = []
    for items in item_lists:
        t0 = time.perf_counter()
        try:
            backend.upload(items, MissionType.MISSION, None)
            t1 = time.perf_counter()
            diff = verify(backend, items, MissionType.MISSION, autopilot)
        except MissionProtocolError as exc:
            failed.append(str(exc))
            continue
        t2 = time.perf_counter()
        if diff is not None:
            failed.append(diff)
            continue
        up_s.append(t1 - t0)
        ver_s.append(t2 - t1)
    total = [a + b for a, b in zip(up_s, ver_s, strict=True)]
    return {
        "verified": len(total),
        "failed": failed,
        "upload_s": statistics.median(up_s) if up_s else None,
        "verify_s": statistics.median(ver_s) if ver_s else None,
        "total_s": statistics.median(total) if total else None,
    }


def one_upload(n: int, loss: float, timing: LinkTiming, repeats: int) -> dict[str, Any]:
    """Median upload / verify seconds of ``repeats`` verified uploads of ``n`` items to one vehicle."""
    faults = Faults(loss=loss, seed=n)
    with MockFleet(1, "px4", faults=faults, item_timeout=timing.item_timeout, item_retries=timing.retries) as fleet:
        link = vehicle_links(fleet, ["v"], timing=timing)["v"]
        backend = PymavlinkBackend(link, threading.Event())
        backend.connect(10.0)
        try:
            stats = timed_uploads(backend, (items_of(n, k) for k in range(repeats)), "px4")
        finally:
            backend.close()
    return {"items": n, "loss": loss, "timing": timing.__dict__, "repeats": repeats, **stats}


def fleet_upload(count: int, mission: Mission) -> dict[str, Any]:
    """One plan (mission + fence + rally per UAV) uploaded to ``count`` vehicles at once."""
    uav = mission.fleet[0]
    many = Mission.model_validate(
        {
            **mission.model_dump(by_alias=True),
            "fleet": [{**uav.model_dump(), "id": f"uav{k + 1}"} for k in range(count)],
        }
    )
    routes = {f"uav{k + 1}": [mission.tasks[k % len(mission.tasks)].id] for k in range(count)}
    plan = straight_plan(many, routes, cruise_altitude=30.0)
    with MockFleet(count, "px4", home=home_of(many)) as fleet:  # at the depot: the upload checks the home
        links = vehicle_links(fleet, list(routes), timing=SPEC)
        t0 = time.perf_counter()
        results = upload_fleet(plan, many, links, UploadOptions(connect_timeout=20.0))
        wall = time.perf_counter() - t0
    per = [r.seconds for r in results.values()]
    return {
        "vehicles": count,
        "wall_s": wall,
        "verified": sum(r.ok for r in results.values()),
        "items_per_vehicle": statistics.median(r.items_sent for r in results.values()),
        "per_vehicle_median_s": statistics.median(per),
        "per_vehicle_max_s": max(per),
        "errors": sorted({r.error for r in results.values() if r.error}),
    }


def run(quick: bool) -> dict[str, Any]:
    mission = Mission.model_validate_json(
        (Path(__file__).resolve().parents[1] / "configs/missions/example.json").read_text()
    )
    repeats = 2 if quick else 5
    sizes = (100, 500, 1000)
    clean = [one_upload(n, 0.0, SPEC, repeats) for n in sizes]
    lossy = [one_upload(n, 0.10, LOOPBACK, repeats) for n in sizes]
    lossy_spec = [one_upload(100, 0.10, SPEC, repeats)]
    fleets = [fleet_upload(1, mission), fleet_upload(24, mission)]
    return {"clean": clean, "loss10": lossy, "loss10_spec_timing": lossy_spec, "fleet": fleets}


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def report(res: dict[str, Any], quick: bool, command: str) -> str:
    base = {r["items"]: r["total_s"] for r in res["clean"]}
    lines = [
        "# Upload + verify benchmark",
        "",
        f"- command: `{command}`{' (quick)' if quick else ''}",
        f"- machine: {machine()}",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        "- link: loopback UDP to `sitl_mocks` PX4 mock vehicles (real sockets, MAVLink 2), pymavlink backend;"
        " a figure is the median of verified uploads (upload, then read-back and item-by-item comparison)",
        f"- timings: spec = {SPEC.timeout} s / {SPEC.item_timeout} s item / {SPEC.retries} retries;"
        f" loopback-tuned = {LOOPBACK.timeout} s / {LOOPBACK.item_timeout} s / {LOOPBACK.retries}",
        "- loss: each message in either direction dropped with probability 0.10",
        "",
        "| items | loss | timing | verified | upload s | verify s | total s | vs clean |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for group, name in (("clean", "spec"), ("loss10", "loopback-tuned"), ("loss10_spec_timing", "spec")):
        for r in res[group]:
            ratio = f"{r['total_s'] / base[r['items']]:.1f}x" if r["total_s"] and base.get(r["items"]) else "-"
            lines.append(
                f"| {r['items']} | {int(r['loss'] * 100)} % | {name} | {r['verified']}/{r['repeats']} | "
                f"{_fmt(r['upload_s'])} | {_fmt(r['verify_s'])} | {_fmt(r['total_s'])} | {ratio} |"
            )
    lines += [
        "",
        "## Several vehicles at once (mission + fence + rally each, spec timing)",
        "",
        "| vehicles | verified | items / vehicle | wall s | per vehicle median s | per vehicle max s | vs 1 vehicle |",
        "|---|---|---|---|---|---|---|",
    ]
    one = res["fleet"][0]["wall_s"]
    for r in res["fleet"]:
        lines.append(
            f"| {r['vehicles']} | {r['verified']}/{r['vehicles']} | {r['items_per_vehicle']} | "
            f"{r['wall_s']:.2f} | {r['per_vehicle_median_s']:.2f} | {r['per_vehicle_max_s']:.2f} | "
            f"{r['wall_s'] / one:.1f}x |"
        )
        for e in r["errors"]:
            lines.append(f"  - error: {e}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="2 repeats instead of 5")
    args = ap.parse_args(argv)
    command = "python -m bench.upload" + (" --quick" if args.quick else "")
    res = run(args.quick)
    publish(OUT, "upload_quick" if args.quick else "upload", report(res, args.quick, command), command, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
