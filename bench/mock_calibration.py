"""The mock's flight model against the real autopilots: ``python -m bench.mock_calibration``.

For each autopilot the conformance flight (take off to 8 m, one waypoint 25 m east, land; recorded on
the real SITL in ``tests/data/conformance/<autopilot>.json`` with the vehicle's own GLOBAL_POSITION_INT
at 2 Hz) is flown by the mock with the same scripted exchange, twice: with the default ``FlightParams``
and with parameters fitted to the recorded track (climb rate, cruise speed, descent rate, each the
median over the middle of its phase). Reported per autopilot and mode: mock / real takeoff-to-touchdown
duration ratio (target within 5 %) and the largest distance between the mock's and the real track at
the same time since takeoff (target 2 m). Trajectory mode has no recording yet: reported as not measured.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl_mocks.vehicle import FlightParams, MockVehicle, Personality
from sitl_mocks.wire import UdpPort
from tests.sitl_mocks.conformance import Script, Station

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "conformance"
OUT = ROOT / "docs" / "bench" / "mock_calibration.md"
SPEEDUP = 5.0


def airborne(track: NDArray[np.float64]) -> tuple[float, float]:
    """(takeoff, touchdown) times: first sample above 0.5 m, then the first one back below 0.3 m."""
    up = np.nonzero(track[:, 3] > 0.5)[0]
    if not len(up):
        raise ValueError("the track never leaves the ground")
    t0 = track[up[0], 0]
    down = np.nonzero((track[:, 0] > t0) & (track[:, 3] < 0.3) & (np.arange(len(track)) > up[0]))[0]
    return float(t0), float(track[down[0], 0]) if len(down) else float(track[-1, 0])


def fitted(track: NDArray[np.float64], base: FlightParams) -> FlightParams:
    """FlightParams with the climb rate, cruise speed and descent rate the recorded vehicle flew."""
    t, e, n, z = track.T
    dt = np.diff(t)
    vz = np.diff(z) / dt
    vh = np.hypot(np.diff(e), np.diff(n)) / dt
    top = float(z.max())
    mid = (z[:-1] > 0.2 * top) & (z[:-1] < 0.8 * top)
    climb = float(np.median(vz[mid & (vz > 0.2)]))
    descent = float(-np.median(vz[mid & (vz < -0.2)]))
    cruise = float(np.median(vh[(vh > 0.5 * vh.max())]))
    return replace(base, climb_rate=climb, land_speed=descent, default_speed=cruise)


def fly_mock(autopilot: Personality, home: tuple[float, float, float], flight: FlightParams) -> NDArray[np.float64]:
    st = Station(listen_port=0, speedup=SPEEDUP)
    port = UdpPort(listen=0, target=("127.0.0.1", st.sock.getsockname()[1]))
    vehicle = MockVehicle(port, 1, autopilot, home=home, speedup=SPEEDUP, flight=flight).start()
    try:
        while st.heartbeat is None:
            st.recv(set(), 0.1)
        script = Script(st, autopilot, home)
        script.wait_ready(30.0)
        rec = script.fly()
    finally:
        vehicle.stop()
        st.close()
    return np.asarray(rec["_track"], dtype=np.float64)


def compare(real: NDArray[np.float64], mock: NDArray[np.float64]) -> dict[str, float]:
    r0, r1 = airborne(real)
    m0, m1 = airborne(mock)
    worst = 0.0
    for row in real[(real[:, 0] >= r0) & (real[:, 0] <= r1)]:
        tau = row[0] - r0 + m0
        p = np.array([np.interp(tau, mock[:, 0], mock[:, k]) for k in (1, 2, 3)])
        worst = max(worst, float(np.linalg.norm(p - row[1:4])))
    return {"real_s": r1 - r0, "mock_s": m1 - m0, "ratio": (m1 - m0) / (r1 - r0), "max_track_m": worst}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], action="append")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for autopilot in args.autopilot or ["ardupilot", "px4"]:
        rec = json.loads((DATA / f"{autopilot}.json").read_text())
        real = np.asarray(rec["_track"], dtype=np.float64)
        home = tuple(rec["home"])
        for name, params in (("default", FlightParams()), ("fitted", fitted(real, FlightParams()))):
            t0 = time.monotonic()
            got = compare(real, fly_mock(autopilot, home, params))
            rows.append({"autopilot": autopilot, "version": rec["version"], "mode": "mission", "model": name,
                         "climb": params.climb_rate, "cruise": params.default_speed, "descent": params.land_speed,
                         **got, "wall_s": time.monotonic() - t0})
            print(rows[-1], flush=True)
    lines = ["# Mock flight model vs the real SITL (`python -m bench.mock_calibration`)", "",
             f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; the conformance flight (take off to 8 m, "
             "25 m east, land) at 5x; real tracks from tests/data/conformance. Targets: duration within 5 %, "
             "track within 2 m at every instant.", "",
             "| autopilot | mode | model | climb / cruise / descent m/s | real s | mock s | ratio | max track m "
             "| met |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        met = abs(r["ratio"] - 1) <= 0.05 and r["max_track_m"] <= 2.0
        lines.append(f"| {r['autopilot']} | {r['mode']} | {r['model']} | {r['climb']:.2f} / {r['cruise']:.2f} / "
                     f"{r['descent']:.2f} | {r['real_s']:.1f} | {r['mock_s']:.1f} | {r['ratio']:.3f} | "
                     f"{r['max_track_m']:.2f} | {'yes' if met else 'NOT met'} |")
    for autopilot in args.autopilot or ["ardupilot", "px4"]:
        lines.append(f"| {autopilot} | trajectory | - | - | - | - | - | - | NOT measured (no recording) |")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
