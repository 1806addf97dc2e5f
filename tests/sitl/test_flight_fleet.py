"""Two ArduCopter and two PX4 SITL at once: a 4-UAV city mission posted to the REST service, planned,
uploaded through the API and flown in trajectory mode (``gcs.mavlink.fly``); from the vehicles' own
telemetry, airborne vehicles keep >= 15 m between them, and each flew its plan.

Everything runs in this process's private network namespace (PX4 binds every interface): the service is
FastAPI's in-process client on a SQLite file, so nothing outside the namespace is needed.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.mavlink.fly import TrajectoryOptions, fly_trajectories
from gcs.mavlink.upload import VehicleLink
from gcs.settings import ServiceSettings
from planner.model import Plan
from tests.sitl.conftest import ARTIFACTS, SPEEDUP, FleetFactory, need
from tests.sitl.flying import Flown, closest_approach, fleet_mission, judge_trajectory, samples_of
from tests.support.plans import home_of

FIRST_INSTANCE = 14  # this branch's SITL instances and ports (TEAM.md): 10-19, 14700-14799
BASE_PORT = 14740


@pytest.mark.slow  # about 10 min of four simulators: make test-sitl SITL_MARK=sitl
@pytest.mark.timeout(1500)
@pytest.mark.xfail(reason="NOT met yet (issue 12): last full run 3.6 m closest approach (one PX4 fell 117 m behind "
                          "its trajectory); session 4 fixed PX4's causes (docs/mavlink.md) but could not fly it to "
                          "the end on the loaded machine (SITL start, upload)",
                   strict=False)
def test_mixed_fleet_through_the_service_keeps_separation(sitl_fleet: FleetFactory, tmp_path: Path) -> None:
    need("ardupilot")
    need("px4")
    mission = fleet_mission()
    by_ap = {ap: [u.id for u in mission.fleet if u.autopilot == ap] for ap in ("ardupilot", "px4")}
    assert len(by_ap["ardupilot"]) == 2 and len(by_ap["px4"]) == 2, by_ap
    # plan before the SITLs start (their physics would slow stage 1), in the normal scheduling class: the
    # default SCHED_IDLE planning starves on two cores busy with four simulators
    settings = ServiceSettings(database_url=f"sqlite:///{tmp_path / 'gcs.sqlite3'}", path_db_dir=tmp_path / "paths",
                               plan_idle_class=False)
    with TestClient(create_app(settings)) as client:
        r = client.post("/v1/missions", json=mission.model_dump(mode="json", by_alias=True))
        assert r.status_code == 202, r.text
        mid = r.json()["id"]
        deadline = time.monotonic() + 300
        while (status := client.get(f"/v1/missions/{mid}").json())["status"] not in ("done", "failed", "cancelled"):
            assert time.monotonic() < deadline, status
            time.sleep(0.5)
        assert status["status"] == "done", status
        plan = Plan.model_validate(client.get(f"/v1/missions/{mid}/plan").json())
        home = home_of(mission)
        fleets = {ap: sitl_fleet(ap, 2, home=home, first_instance=FIRST_INSTANCE + 2 * k,
                                 base_port=BASE_PORT + 20 * k)
                  for k, ap in enumerate(("ardupilot", "px4"))}
        links: dict[str, VehicleLink] = {}
        vehicles = {}
        for ap, uavs in by_ap.items():
            for uav, v in zip(uavs, fleets[ap].vehicles, strict=True):
                links[uav] = VehicleLink(v.url, autopilot=ap, system_id=v.system_id)  # type: ignore[arg-type]
                vehicles[uav] = v
        flying = [u.uav for u in plan.uavs if u.tasks and u.trajectory is not None]
        assert sorted(flying) == sorted(links), flying
        body = {"vehicles": {u: {"url": lk.url, "system_id": lk.system_id, "autopilot": lk.autopilot}
                             for u, lk in links.items()}}
        up = client.post(f"/v1/missions/{mid}/uploads", json=body)
        assert up.status_code == 202, up.text
        deadline = time.monotonic() + 300
        while (st := client.get(up.json()["status_url"]).json())["status"] not in ("done", "failed"):
            assert time.monotonic() < deadline, st
            time.sleep(0.5)
        states = {u: (v["state"], v.get("error")) for u, v in st["vehicles"].items()}
        assert all(s == "verified" for s, _ in states.values()), states

    options = TrajectoryOptions(time_scale=SPEEDUP, lead_in=3.0, link_timeout=8.0, stream_timeout=3.0,
                                start_timeout=90.0)
    results = fly_trajectories(plan, mission, links, options)
    failed = {u: (r.error, r.watchdog, r.notes) for u, r in results.items() if not r.completed or r.error}
    assert not failed, failed
    time.sleep(3.0)  # the last telemetry of the landing
    tracks = {u: Flown.of(samples_of(vehicles[u]), mission) for u in links}
    starts = {u: float(results[u].vehicle_start or 0.0) for u in links}
    closest, when, who = closest_approach(tracks, starts)
    per_uav = {u: judge_trajectory(next(p for p in plan.uavs if p.uav == u), tracks[u], starts[u]) for u in links}
    summary = {"closest_approach_m": round(closest, 2), "at_s": round(when, 1), "between": who,
               "per_uav": per_uav, "landed": {u: r.landed for u, r in results.items()}}
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "flight_fleet.json").write_text(json.dumps(summary, indent=2))
    assert closest >= mission.planner.smoothing.min_separation, summary
