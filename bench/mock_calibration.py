"""The mock's flight model against the real autopilots: ``python -m bench.mock_calibration``.

For each autopilot the real city flights of ``tests/data/flights/<autopilot>.json.gz`` (recorded by
``python -m tests.sitl_mocks.record_flight``: ArduCopter 4.7.0-dev and PX4 v1.16.0 SIH SITL, one UAV,
three tasks, about 300 s) are flown again by the mock on the same plan:

- mission mode: the recorded items uploaded and the recorded navigation parameters set by raw PARAM_SET
  (``tests.sitl_mocks.conformance``: no GCS code), then arm, mission mode, start;
- trajectory mode: the recorded trajectory streamed by the GCS's own ``fly_trajectories`` (GUIDED
  SET_POSITION_TARGET_GLOBAL_INT / OFFBOARD SET_POSITION_TARGET_LOCAL_NED), as in the real flight.

Reported per autopilot and mode: takeoff-to-touchdown time (first climb through 0.5 m to the last
descent through it, each on its own vehicle's clock) of mock and real, their ratio (target within
5 %), and the largest distance between the mock's and the real position at the same time since
takeoff (target 2 m). Written to docs/bench/mock_calibration.md.
"""

from __future__ import annotations

import argparse
import gzip
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl_mocks.vehicle import FlightParams, MockVehicle, Personality, TelemetrySample
from sitl_mocks.wire import UdpPort

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "flights"
OUT = ROOT / "docs" / "bench" / "mock_calibration.md"
SPEEDUP = 10.0
TRAJECTORY_SPEEDUP = 5.0  # the setpoint stream runs on the GCS's wall clock: the real flights' speed-up
AIRBORNE = 0.5  # m above home: the height whose crossings mark takeoff and touchdown
# the PX4 SITL's airframe drag per unit of mass (SIH_KDV / SIH_MASS of v1.16.0's SIH quadcopter, as
# tests/sitl/flying.sih_drag reads it from the vehicle): the mock's PX4 flies with it (FlightParams.drag)
PX4_SIH_DRAG = 1.0


def recording(autopilot: str) -> dict[str, Any]:
    with gzip.open(DATA / f"{autopilot}.json.gz", "rt") as f:
        out: dict[str, Any] = json.load(f)
    return out


def crossings(track: NDArray[np.float64]) -> tuple[float, float]:
    """(takeoff, touchdown): the first climb through ``AIRBORNE`` m and the last descent through it."""
    t, z = track[:, 0], track[:, 3]
    up = np.flatnonzero((z[:-1] < AIRBORNE) & (z[1:] >= AIRBORNE))
    down = np.flatnonzero((z[:-1] >= AIRBORNE) & (z[1:] < AIRBORNE))
    if not len(up) or not len(down):
        raise ValueError("the track does not take off and land")

    def at(k: int) -> float:
        w = (AIRBORNE - z[k]) / (z[k + 1] - z[k])
        return float(t[k] + w * (t[k + 1] - t[k]))

    return at(int(up[0])), at(int(down[-1]))


def compare(real: NDArray[np.float64], mock: NDArray[np.float64]) -> dict[str, float]:
    """Durations, their ratio and the worst distance at the same time since takeoff (and when)."""
    r0, r1 = crossings(real)
    m0, m1 = crossings(mock)
    rows = real[(real[:, 0] >= r0) & (real[:, 0] <= r1)]
    tau = rows[:, 0] - r0 + m0
    got = np.stack([np.interp(tau, mock[:, 0], mock[:, k]) for k in (1, 2, 3)], axis=1)
    dist = np.linalg.norm(got - rows[:, 1:4], axis=1)
    k = int(np.argmax(dist))
    return {"real_s": r1 - r0, "mock_s": m1 - m0, "ratio": (m1 - m0) / (r1 - r0), "max_track_m": float(dist[k]),
            "worst_at_s": float(rows[k, 0] - r0), "mean_track_m": float(dist.mean())}


def mock_track(vehicle: MockVehicle) -> NDArray[np.float64]:
    """[t, e, n, u] of the mock's own log (simulated time), every 0.1 s."""
    return track_of(list(vehicle.log))


def track_of(log: list[TelemetrySample]) -> NDArray[np.float64]:
    rows = [(s.t, *s.position) for s in log]
    arr = np.asarray(rows, dtype=np.float64)
    keep = np.concatenate([[True], np.diff(np.floor(arr[:, 0] * 10)) > 0])
    out: NDArray[np.float64] = arr[keep]
    return out


def fly_mission(rec: dict[str, Any], speedup: float = SPEEDUP) -> NDArray[np.float64]:
    """The recorded mission flown by the mock: items and parameters as the real vehicle got them."""
    from tests.sitl_mocks.conformance import Item, Script, Station

    autopilot: Personality = rec["autopilot"]
    lat, lon, alt = rec["home"]
    home = (float(lat), float(lon), float(alt))
    st = Station(listen_port=0, speedup=speedup)
    port = UdpPort(listen=0, target=("127.0.0.1", st.sock.getsockname()[1]))
    vehicle = MockVehicle(port, 1, autopilot, home=home, speedup=speedup).start()
    try:
        while st.heartbeat is None:
            st.recv(set(), 0.1)
        script = Script(st, autopilot, home)
        script.wait_ready(30.0)
        items = [Item(f, c, (p1, p2, p3, p4), x, y, z, ac) for f, c, p1, p2, p3, p4, x, y, z, ac
                 in rec["mission"]["items"]]
        assert script.upload(items)["ack"] == 0
        for name, (value, ptype) in rec["mission"]["params"].items():
            got = script.param_set(name, value, ptype, bytewise=autopilot == "px4" and ptype != 9)
            assert got.get("value") == round(float(np.float32(value)), 5), (name, got)  # confirmed, as the GCS does
        ap = autopilot == "ardupilot"
        script.mode(1, 4) if ap else script.mode(1, 4, 3)
        deadline = time.monotonic() + 30
        while script.command(400, 1)["result"] != 0:
            assert time.monotonic() < deadline, "the mock does not arm"
            time.sleep(0.2)
        script.mode(1, 3) if ap else script.mode(1, 4, 4)
        assert script.command(300, 0, 0)["result"] == 0
        took_off = False
        deadline = time.monotonic() + 2.0 * rec["mission"]["judged"]["flown_s"] / speedup + 60
        while time.monotonic() < deadline:
            time.sleep(0.2)
            took_off |= vehicle.position[2] > 1.0
            if took_off and not vehicle.armed:
                break
        return mock_track(vehicle)
    finally:
        vehicle.stop()
        st.close()


def fly_trajectory(rec: dict[str, Any], speedup: float = SPEEDUP) -> NDArray[np.float64]:
    """The recorded trajectory streamed to the mock by the GCS's ``fly_trajectories``, as in the real flight."""
    from gcs.mavlink.fly import TrajectoryOptions, fly_trajectories
    from gcs.mavlink.upload import VehicleLink
    from planner.model import Mission, Plan, Trajectory, UavPlan
    from sitl_mocks.process_fleet import ProcessMockFleet, VehicleSpec

    if "mission_spec" in rec:
        mission = Mission.model_validate(rec["mission_spec"])
    else:  # the first recordings left the mission out: it is the seeded city mission of tests/sitl/flying.py
        from tests.sitl.flying import city_mission

        mission = city_mission(rec["autopilot"])
    uav = mission.fleet[0].id
    if "planned" in rec:
        tr = rec["planned"]
        up = UavPlan.model_construct(uav=uav, tasks=[], departure_delay=rec["departure_delay"],  # type: ignore[call-arg]
                                     trajectory=Trajectory(t=tr["t"], position=tr["position"], velocity=tr["velocity"],
                                                           acceleration=tr["acceleration"] or None))
        plan = Plan.model_construct(uavs=[up])  # type: ignore[call-arg]  # fly_trajectories reads its uavs only
    else:  # the first recordings left the planned trajectory out: the seeded planner makes it again
        from planner.pipeline import plan_mission

        plan = plan_mission(mission)
        assert plan.uavs[0].trajectory is not None
        planned = plan.uavs[0].trajectory.t[-1] - plan.uavs[0].trajectory.t[0]
        assert abs(planned - rec["trajectory"]["judged"]["planned_s"]) < 0.01, "not the recorded plan"
    # as the real flight (tests/sitl/flying.py), but a longer link watchdog: on a loaded machine a mock's
    # heartbeat can be late
    # the drag the GCS fed forward in the recorded flight (none before it did)
    gcs_drag = float(rec["trajectory"]["judged"].get("drag") or 0.0)
    options = TrajectoryOptions(time_scale=speedup, lead_in=3.0, link_timeout=20.0, stream_timeout=3.0,
                                start_timeout=60.0, drag=gcs_drag)
    flight = FlightParams(drag=PX4_SIH_DRAG) if rec["autopilot"] == "px4" else None
    spec = VehicleSpec(1, rec["autopilot"], tuple(rec["home"]), speedup, flight=flight)
    with ProcessMockFleet([spec], processes=1) as fleet:  # its own process: the GCS's streams keep the GIL
        link = VehicleLink(fleet.urls[0], rec["autopilot"], system_id=fleet.system_ids[0])
        res = fly_trajectories(plan, mission, {uav: link}, options)[uav]
        assert res.completed, (res.error, res.notes)
        deadline = time.monotonic() + 30.0
        while fleet.states()[0].armed and time.monotonic() < deadline:
            time.sleep(0.5)  # the last of the landing
        return track_of(fleet.logs()[0].telemetry)


def calibrate(autopilot: str, mode: str, speedup: float = SPEEDUP) -> dict[str, Any]:
    rec = recording(autopilot)
    real = np.asarray(rec[mode]["track"], dtype=np.float64)[:, :4]
    t0 = time.monotonic()
    mock = fly_mission(rec, speedup) if mode == "mission" else fly_trajectory(rec, min(speedup, TRAJECTORY_SPEEDUP))
    return {"autopilot": autopilot, "version": rec["version"], "mode": mode, **compare(real, mock),
            "wall_s": time.monotonic() - t0}


def report(rows: list[dict[str, Any]]) -> str:
    lines = ["# Mock flight model vs the real SITL (`python -m bench.mock_calibration`)", "",
             f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; the city flights of tests/data/flights "
             "(one UAV, three tasks, ~300 s; real at 5x, mock at "
             f"{SPEEDUP:g}x in mission and {TRAJECTORY_SPEEDUP:g}x in trajectory mode, both on simulated time). "
             "Targets: duration within 5 %, track within 2 m at every "
             "instant (same time since takeoff).", "",
             "| autopilot | mode | real s | mock s | mock / real | max track m (at s) | mean track m | targets |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['autopilot']} | {r['mode']} | - | - | - | - | - | failed: {r['error']} |")
            continue
        dur = abs(r["ratio"] - 1) <= 0.05
        track = r["max_track_m"] <= 2.0
        lines.append(f"| {r['autopilot']} | {r['mode']} | {r['real_s']:.1f} | {r['mock_s']:.1f} | {r['ratio']:.3f} | "
                     f"{r['max_track_m']:.2f} ({r['worst_at_s']:.0f}) | {r['mean_track_m']:.2f} | "
                     f"duration: {'met' if dur else '**NOT met**'}; track: {'met' if track else '**NOT met**'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], action="append")
    ap.add_argument("--mode", choices=["mission", "trajectory"], action="append")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/bench alone")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for autopilot in args.autopilot or ["ardupilot", "px4"]:
        for mode in args.mode or ["mission", "trajectory"]:
            try:
                rows.append(calibrate(autopilot, mode))
            except (AssertionError, ValueError) as exc:
                rows.append({"autopilot": autopilot, "mode": mode, "error": f"{type(exc).__name__}: {exc}"[:200]})
            print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    text = report(rows)
    if not args.no_write:
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
