"""Flights on the real autopilots (ArduCopter 4.7.0-dev and PX4 v1.16.0 SITL): how well they keep the plan.

``python -m bench.sitl_flight [--speedup 5] [--autopilot ardupilot px4]`` flies the one-UAV, three-task
city mission of ``tests/sitl/flying.py`` per autopilot in mission mode and in trajectory mode and writes
docs/bench/sitl_flight.md: in mission mode the flown / planned duration (take-off to touchdown), the
largest distance of an airborne sample from the planned trajectory's path and the closest flown approach
to the real obstacles (the plan keeps the safety margin, 5 m); in trajectory mode the largest distance from
the planned position at the same trajectory time and the duration ratio. Everything is judged from the
vehicle's own GLOBAL_POSITION_INT on its own clock. PX4 binds every interface and ArduCopter's SITL its RC
input port, so the flights run in a private network namespace (this command re-runs itself under
``unshare --net`` for them unless it already is in one).
Builds: ARDUPILOT_SITL and PX4_SITL (see tests/sitl/conftest.py).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import machine

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "bench" / "sitl_flight.md"
INSTANCE = 16  # issue-12-flight's SITL instances / ports (10-19, 14700-14799)
BASE_PORT = 14760
TODAY = {  # the figures before this work (mission mode, fence left out)
    "ardupilot": "+29 % (204.8 s vs 158.8 s), 2.3-2.9 m from the trajectory, 0.06 m from the inflated obstacles",
    "px4": "+17-19 % (4 runs), 2.3-2.9 m from the trajectory, one run in four 0.21 m inside the inflated obstacles",
}


def fly(autopilot: str, speedup: float) -> dict[str, Any]:
    """Both modes on one autopilot, each on a fresh SITL; returns what was measured (or the error)."""
    from sitl_mocks.sitl import SitlFleet
    from tests.sitl.flying import city_mission, fly_mission, fly_trajectory
    from tests.support.plans import home_of

    mission = city_mission(autopilot)  # type: ignore[arg-type]
    out: dict[str, Any] = {}
    for mode in ("mission", "trajectory"):
        started = time.monotonic()
        try:
            with SitlFleet(1, autopilot, home=home_of(mission), first_instance=INSTANCE,  # type: ignore[arg-type]
                           base_port=BASE_PORT, speedup=speedup,
                           artifacts=ROOT / "artifacts" / "sitl" / f"bench_{autopilot}_{mode}") as fleet:
                fn = fly_mission if mode == "mission" else fly_trajectory
                out[mode] = fn(fleet, mission, autopilot, speedup, BASE_PORT)  # type: ignore[arg-type]
        except (AssertionError, Exception) as exc:  # a failed flight is a figure too: say what happened
            out[mode] = {"error": f"{type(exc).__name__}: {exc}"[:400]}
        out[mode]["wall_s"] = round(time.monotonic() - started, 1)
    return out


def in_namespace(autopilot: str, speedup: float) -> dict[str, Any]:
    """Run ``fly`` in a private network namespace (a child process) and read its result."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        target = Path(f.name)
    inner = f"ip link set lo up && exec {sys.executable} -m bench.sitl_flight --child {autopilot} " \
            f"--speedup {speedup:g} --json {target}"
    for prefix in (["unshare", "--net"], ["unshare", "--user", "--map-root-user", "--net"]):
        if subprocess.call([*prefix, "true"], stderr=subprocess.DEVNULL) == 0:
            subprocess.call([*prefix, "sh", "-c", inner], cwd=ROOT)
            break
    else:
        return {m: {"error": "no private network namespace (unshare --net)"} for m in ("mission", "trajectory")}
    try:
        result: dict[str, Any] = json.loads(target.read_text())
    except (OSError, ValueError) as exc:
        result = {m: {"error": f"the {autopilot} run left no result: {exc}"} for m in ("mission", "trajectory")}
    target.unlink(missing_ok=True)
    return result


def verdict(ok: bool) -> str:
    return "met" if ok else "**NOT met**"


def report(results: dict[str, dict[str, Any]], speedup: float, wall: float) -> str:
    lines = [
        "# Flights on the real autopilots",
        "",
        f"`python -m bench.sitl_flight --speedup {speedup:g}` on {dt.date.today().isoformat()}, {machine()}; "
        f"{wall:.0f} s wall, load average at the end {os.getloadavg()[0]:.1f} / {os.getloadavg()[2]:.1f} "
        "(1 / 15 min; the machine is shared). One UAV, three tasks over the 36-obstacle city (`tests/sitl/flying.py`), "
        "ArduCopter 4.7.0-dev (git 2598e9d4b2e7) and PX4 v1.16.0 SIH SITL at the speed-up above; judged "
        "from the vehicle's own GLOBAL_POSITION_INT on its own clock (simulated time).",
        "",
        "| autopilot | mode | planned s | flown s | flown / planned | max deviation m | closest to obstacles m "
        "| task miss m | targets |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for ap, modes in results.items():
        m = modes.get("mission", {})
        if "error" in m:
            lines.append(f"| {ap} | mission | - | - | - | - | - | - | flight failed: {m['error']} |")
        else:
            ok_t = abs(m["duration_ratio"] - 1) <= 0.10
            ok_d = m["max_deviation_m"] <= 3.0
            ok_c = m["min_clearance_m"] >= m["margin_m"]
            ok_k = max(m["task_miss_m"].values()) <= 2.0
            lines.append(
                f"| {ap} | mission | {m['planned_s']} | {m['flown_s']} | {m['duration_ratio']:.3f} "
                f"| {m['max_deviation_m']} | {m['min_clearance_m']} | {max(m['task_miss_m'].values())} "
                f"| duration <= 10 %: {verdict(ok_t)}; <= 3 m: {verdict(ok_d)}; margin kept: {verdict(ok_c)}; "
                f"tasks <= 2 m: {verdict(ok_k)} (predicted {m.get('predicted_s')} s) |")
        tr = modes.get("trajectory", {})
        if "error" in tr:
            lines.append(f"| {ap} | trajectory | - | - | - | - | - | - | flight failed: {tr['error']} |")
        else:
            ok_e = tr["max_error_m"] <= 2.0
            ok_r = abs(tr["duration_ratio"] - 1) <= 0.03
            lines.append(
                f"| {ap} | trajectory | {tr['planned_s']} | {tr['flown_s']} | {tr['duration_ratio']:.3f} "
                f"| {tr['max_error_m']} (at {tr['max_error_at_s']} s) | - | - "
                f"| <= 2 m: {verdict(ok_e)}; duration <= 3 %: {verdict(ok_r)}; landed: {tr.get('landed')} |")
    lines += ["", "Before this work (issue 12, mission mode): "
              + "; ".join(f"{ap}: {TODAY[ap]}" for ap in results if ap in TODAY) + ".", "",
              "Raw results (the error profile around each worst sample too): "
              "`artifacts/sitl/bench_sitl_flight.json`.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=float(os.environ.get("SITL_SPEEDUP", "5")))
    ap.add_argument("--autopilot", nargs="*", default=["ardupilot", "px4"])
    ap.add_argument("--quick", action="store_true", help="(accepted for make bench; the flights are short)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        result = fly(args.child, args.speedup)
        args.json.write_text(json.dumps(result))
        return 0
    started = time.monotonic()
    from sitl_mocks.sitl import in_private_netns

    # PX4 binds every interface, ArduCopter's SITL its RC input: both fly in a private network namespace
    results = {a: (fly(a, args.speedup) if in_private_netns() else in_namespace(a, args.speedup))
               for a in args.autopilot}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(report(results, args.speedup, time.monotonic() - started))
    raw = ROOT / "artifacts" / "sitl" / "bench_sitl_flight.json"
    raw.parent.mkdir(parents=True, exist_ok=True)
    raw.write_text(json.dumps(results, indent=1))
    print(OUT.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
