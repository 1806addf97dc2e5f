"""Record real flights for the mock's flight model: ``python -m tests.sitl_mocks.record_flight ardupilot|px4``.

Flies the one-UAV city mission of ``tests/sitl/flying.py`` (about 300 s) on a fresh SITL of the autopilot,
once in mission mode (the GCS's upload, ``speeds="model"``) and once in trajectory mode (GUIDED / OFFBOARD
setpoints), and writes ``tests/data/flights/<autopilot>.json.gz``: the autopilot's version, the mission,
the uploaded items, the navigation parameters the GCS set (PARAM_SET, confirmed), the planned trajectory
(for the trajectory mode's setpoints) and the vehicle's own track (GLOBAL_POSITION_INT on its own clock,
5 Hz, local ENU at home, airborne by its own land detector). ``bench/mock_calibration.py`` and
``tests/sitl_mocks/test_flight_model.py`` fly the mock on the same plan and compare. Runs itself in a
private network namespace (``unshare --net``).
"""

from __future__ import annotations

import argparse
import gzip
import json
import time
from pathlib import Path
from typing import Any

from tests.sitl_mocks.record import in_private_network

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "flights"
SPEEDUP = 5.0
INSTANCE, BASE_PORT = 22, 14820
VERSIONS = {"ardupilot": "ArduCopter 4.7.0-dev (git 2598e9d4b2e7, ../shared/sitl)",
            "px4": "PX4 v1.16.0 (6ea353915, SIH quadcopter 10040, ../shared/sitl)"}


def track_of(vehicle: Any, origin: tuple[float, float, float]) -> list[list[float]]:
    """[t, east, north, up, airborne] at most every 0.2 s of the vehicle's clock."""
    import pymap3d

    from tests.sitl.flying import samples_of

    out: list[list[float]] = []
    for s in samples_of(vehicle):
        if out and s.t - out[-1][0] < 0.19:
            continue
        e, n, _ = pymap3d.geodetic2enu(s.lat, s.lon, origin[2], *origin)
        out.append([round(s.t, 3), round(float(e), 3), round(float(n), 3), round(s.rel, 3), int(s.airborne)])
    return out


def record(autopilot: str, speedup: float) -> dict[str, Any]:
    from gcs.mavlink.builder import BuildOptions, build_mission, navigation_parameters
    from gcs.mavlink.fly import TrajectoryOptions
    from planner.pipeline import plan_mission
    from sitl_mocks.sitl import SitlFleet
    from tests.sitl.flying import city_mission, fly_mission, fly_trajectory
    from tests.support.plans import home_of

    mission = city_mission(autopilot)  # type: ignore[arg-type]
    plan = plan_mission(mission)
    up = plan.uavs[0]
    assert up.trajectory is not None
    uav = mission.fleet[0]
    build = BuildOptions(speeds="model")
    built = build_mission(up, mission, autopilot, build)  # type: ignore[arg-type]
    home = home_of(mission)
    tr = up.trajectory
    out: dict[str, Any] = {
        "autopilot": autopilot, "version": VERSIONS[autopilot], "speedup": speedup, "home": list(home),
        "recorded": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "mission_spec": mission.model_dump(mode="json"),
        "planned": {"t": [round(x, 3) for x in tr.t],
                       "position": [[round(c, 3) for c in p] for p in tr.position],
                       "velocity": [[round(c, 3) for c in v] for v in tr.velocity],
                       "acceleration": [[round(c, 3) for c in a] for a in (tr.acceleration or [])]},
        "departure_delay": up.departure_delay,
    }
    headroom = TrajectoryOptions().headroom
    for mode in ("mission", "trajectory"):
        t0 = time.monotonic()
        with SitlFleet(1, autopilot, home=home, first_instance=INSTANCE, base_port=BASE_PORT,  # type: ignore[arg-type]
                       speedup=speedup) as fleet:
            if mode == "mission":
                judged = fly_mission(fleet, mission, autopilot, speedup, BASE_PORT, build=build)  # type: ignore[arg-type]
                params = navigation_parameters(uav, autopilot)  # type: ignore[arg-type]
                extra: dict[str, Any] = {"options": {"speeds": "model"}, "items": [
                    [i.frame, int(i.command), i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, i.autocontinue]
                    for i in built.items]}
            else:
                judged = fly_trajectory(fleet, mission, autopilot, speedup, BASE_PORT)  # type: ignore[arg-type]
                params = navigation_parameters(uav, autopilot, headroom)  # type: ignore[arg-type]
                extra = {"headroom": headroom}
            track = track_of(fleet.vehicles[0], home)
        out[mode] = {"params": {k: [v, t] for k, (v, t) in params.items()}, **extra, "judged": judged,
                     "wall_s": round(time.monotonic() - t0, 1),
                     "track": track}
        print(mode, {k: v for k, v in judged.items() if not isinstance(v, list | dict)}, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("autopilot", choices=["ardupilot", "px4"])
    ap.add_argument("--speedup", type=float, default=SPEEDUP)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    if (code := in_private_network("tests.sitl_mocks.record_flight", argv)) is not None:
        return code
    out = args.out or DATA / f"{args.autopilot}.json.gz"
    body = record(args.autopilot, args.speedup)
    out.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(out, "wt") as f:
        json.dump(body, f, separators=(",", ":"))
    print(f"wrote {out} ({out.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
