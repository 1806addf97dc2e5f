"""Flight operations on real ArduCopter SITL (issue 14), through the service's flights API and FlightRunner:
an abort mid-flight confirmed from each vehicle's own HEARTBEAT and flown down, and a SITL process killed
mid-mission whose remaining tasks are re-planned onto the other vehicle and flown.

Judged from the vehicles' own telemetry on the harness's second link (``tests.sitl.flying``), not from what
the service says it did. The plan is a stand-in (straight legs, ``tests.support.plans.straight_plan``) so the
flights stay short; the re-plan is the real ``planner.replan`` run by the service.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.flights.settings import FlightSettings
from gcs.settings import ConfiguredVehicle
from planner.model import Mission, Plan
from sitl_mocks.sitl import SitlFleet, SitlVehicle
from tests.gcs.api.support import make_settings
from tests.sitl.conftest import SPEEDUP, FleetFactory
from tests.sitl.flying import Flown, samples_of
from tests.support.plans import example_mission, home_of, straight_plan
from tests.support.waiting import wait_for

FIRST_INSTANCE = 17  # this branch's SITL instances and ports (TEAM.md): 10-19, 14700-14799
BASE_PORT = 14780
# uav1's route is the longer one, so it is still on it when uav2's loss is noticed and re-planned
ROUTES = {"uav1": ["near-east", "east-2", "east-3", "east-4"], "uav2": ["near-north", "north-2"]}
ARDUCOPTER_MODES = {6: "rtl", 9: "land"}  # HEARTBEAT.custom_mode of ArduCopter


def ops_mission() -> Mission:
    """The example mission's depot, six tasks 40-110 m out and one building well off the routes, both UAVs
    ArduCopter (the building keeps planner.replan off a world without obstacles)."""
    mission = example_mission()
    dx, dy, _ = mission.depot.position
    far = {"kind": "box", "min": [dx + 150, dy - 150, 0.0], "max": [dx + 170, dy - 130, 30.0]}
    body = mission.model_dump(by_alias=True)
    body["fleet"] = [{**u, "autopilot": "ardupilot"} for u in body["fleet"]]
    return Mission.model_validate({**body, "obstacles": [far], "tasks": [
        {"id": "near-east", "position": [dx + 45, dy + 10, 12.0], "service_time": 2.0},
        {"id": "east-2", "position": [dx + 55, dy - 25, 12.0], "service_time": 1.0},
        {"id": "east-3", "position": [dx + 100, dy - 40, 12.0], "service_time": 1.0},
        {"id": "east-4", "position": [dx + 60, dy - 75, 12.0], "service_time": 1.0},
        {"id": "near-north", "position": [dx - 15, dy + 40, 12.0], "service_time": 2.0},
        {"id": "north-2", "position": [dx - 45, dy + 50, 12.0], "service_time": 1.0}]})


def ops_plan_fn(mission: Mission, *args: Any, **kwargs: Any) -> Plan:
    """The planner stand-in (runs in the service's planning process)."""
    m = ops_mission()
    return straight_plan(m, ROUTES, cruise_altitude=12.0)


@dataclass
class Ops:
    client: TestClient
    fleet: SitlFleet
    mission: Mission
    mid: str
    names: dict[str, str]  # uav -> vehicle name

    def wait(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        return wait_for(predicate, timeout, what, poll=0.25)

    def flight(self, fid: str) -> dict[str, Any]:
        r = self.client.get(f"/v1/missions/{self.mid}/flights/{fid}")
        assert r.status_code == 200, r.text
        out: dict[str, Any] = r.json()
        return out

    def end(self, fid: str, timeout: float) -> tuple[dict[str, Any], dict[str, Any]]:
        done = self.wait(lambda: (f := self.flight(fid))["state"] not in ("starting", "flying", "aborting") and f,
                         timeout, "the flight's end")
        report: dict[str, Any] = self.client.get(f"/v1/missions/{self.mid}/flights/{fid}/report").json()
        return done, report

    def ready_and_uploaded(self) -> None:
        def ready(name: str) -> bool:
            s = self.client.get(f"/v1/vehicles/{name}").json()
            return bool(s["status"] == "connected" and s["state"]["home"] and (s["state"]["gps_fix"] or 0) >= 3
                        and s["state"]["battery_remaining"] is not None)

        for name in self.names.values():
            self.wait(functools.partial(ready, name), 60, f"{name} ready")
        body = {"vehicles": {u: {"vehicle": n} for u, n in self.names.items()}}
        r = self.client.post(f"/v1/missions/{self.mid}/uploads", json=body)
        assert r.status_code == 202, r.text
        url = r.json()["status_url"]
        got = self.wait(lambda: (j := self.client.get(url).json())["status"] in ("done", "failed") and j, 120,
                        "the upload")
        assert all(v["state"] == "verified" for v in got["vehicles"].values()), got

    def fly(self, replan: bool) -> str:
        """Start the flight; a start refused by arming right after boot (EKF not yet on GPS) is tried again."""
        body = {"vehicles": {u: {"vehicle": n} for u, n in self.names.items()}, "mode": "mission",
                "time_scale": SPEEDUP, "replan": replan}
        deadline = time.monotonic() + 90
        while True:
            r = self.client.post(f"/v1/missions/{self.mid}/flights", json=body)
            assert r.status_code == 202, r.text
            fid: str = r.json()["id"]
            started = functools.partial(lambda f_id: (f := self.flight(f_id))["state"] != "starting" and f, fid)
            got = self.wait(started, 60, "the start")
            errors = {u: v["error"] for u, v in got["vehicles"].items() if v["phase"] == "failed"}
            if not errors:
                return fid
            never_up = all(not v["airborne_seen"] for v in got["vehicles"].values())
            assert never_up and time.monotonic() < deadline and all("arm" in str(e).lower()
                                                                    for e in errors.values()), errors
            self.end(fid, 60)
            time.sleep(2.0)


@contextmanager
def ops_rig(sitl_fleet: FleetFactory, tmp_path: Path) -> Iterator[Ops]:
    mission = ops_mission()
    fleet = sitl_fleet("ardupilot", 2, home=home_of(mission), first_instance=FIRST_INSTANCE, base_port=BASE_PORT)
    names = {"uav1": "copter-1", "uav2": "copter-2"}
    vehicles = {n: ConfiguredVehicle(url=fleet.urls[i], system_id=fleet.system_ids[i], autopilot="ardupilot")
                for i, n in enumerate(names.values())}
    # lost_after 4 s (20 mission s at 5x): a HEARTBEAT starved for 3 s on the loaded machine is not a lost vehicle
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'gcs.sqlite3'}", None), vehicles=vehicles,
                             plan_idle_class=False, flights=FlightSettings(lost_after=4.0))
    with TestClient(create_app(settings, plan_fn=ops_plan_fn)) as client:
        r = client.post("/v1/missions", json=mission.model_dump(mode="json", by_alias=True))
        assert r.status_code == 202, r.text
        ops = Ops(client, fleet, mission, r.json()["id"], names)
        ops.wait(lambda: client.get(f"/v1/missions/{ops.mid}").json()["status"] == "done", 120, "the plan")
        ops.ready_and_uploaded()
        yield ops


def _modes_after(fleet: SitlFleet, k: int, since_boot_s: float) -> set[str]:
    """The modes vehicle ``k``'s own HEARTBEATs showed from its boot time ``since_boot_s`` on."""
    out = set()
    for r in fleet.vehicles[k].telemetry("HEARTBEAT"):
        if r.boot_ms is None or r.boot_ms / 1000.0 >= since_boot_s:
            out.add(ARDUCOPTER_MODES.get(int(r.fields.get("custom_mode", -1)), str(r.fields.get("custom_mode"))))
    return out


def _down_after(vehicle: SitlVehicle, since_boot_s: float) -> bool:
    """The vehicle was airborne at or after its boot time ``since_boot_s`` and is on the ground (disarmed) now."""
    got = [s for s in samples_of(vehicle) if s.t >= since_boot_s]
    return bool(got) and got[0].airborne and not got[-1].airborne


@pytest.mark.timeout(300)
def test_abort_mid_flight_is_confirmed_and_flown_down(sitl_fleet: FleetFactory, tmp_path: Path) -> None:
    """Both vehicles airborne on their missions, a first task reached; abort all with RTL: every vehicle is
    confirmed in RTL from its HEARTBEAT (the API answer and the record), its own telemetry shows RTL, and it lands
    (disarms) at home."""
    with ops_rig(sitl_fleet, tmp_path) as ops:
        fid = ops.fly(replan=False)
        ops.wait(lambda: all(v["phase"] == "airborne" for v in ops.flight(fid)["vehicles"].values()), 90,
                 "both airborne")
        ops.wait(lambda: any(v["reached"] for v in ops.flight(fid)["vehicles"].values()), 60, "a first task reached")
        boot = {k: samples_of(v)[-1].t for k, v in enumerate(ops.fleet.vehicles)}
        r = ops.client.post(f"/v1/missions/{ops.mid}/flights/{fid}/abort", json={"action": "rtl"})
        assert r.status_code == 200, r.text
        answers = r.json()["vehicles"]
        assert set(answers) == {"uav1", "uav2"}, answers
        assert all("confirmed (mode rtl)" in a for a in answers.values()), answers
        for k, vehicle in enumerate(ops.fleet.vehicles):
            ops.wait(functools.partial(_down_after, vehicle, boot[k]), 120, f"vehicle {k + 1} down after the abort")
        done, _ = ops.end(fid, 60)
        for uav, v in done["vehicles"].items():
            assert v["abort"] == "rtl" and v["abort_confirmed"], (uav, v)
            assert v["phase"] == "landed", (uav, v)
        assert done["state"] == "aborted", (done["state"], done.get("reason"))
        depot = np.asarray(ops.mission.depot.position)[:2]
        for k, vehicle in enumerate(ops.fleet.vehicles):
            assert "rtl" in _modes_after(ops.fleet, k, boot[k]), _modes_after(ops.fleet, k, boot[k])
            flown = Flown.of(samples_of(vehicle), ops.mission)
            assert not flown.airborne[-1], "still airborne"
            touchdown = flown.flight()[1]
            assert np.linalg.norm(flown.p[touchdown, :2] - depot) <= 5.0, flown.p[touchdown]
            # it turned back before finishing its mission: some task of its route was never reached
            uav = f"uav{k + 1}"
            unreached = [t for t in ROUTES[uav] if t not in done["vehicles"][uav]["reached"]]
            assert unreached, (uav, done["vehicles"][uav]["reached"])


@pytest.mark.timeout(300)
def test_a_killed_sitl_has_its_tasks_replanned_and_flown(sitl_fleet: FleetFactory, tmp_path: Path) -> None:
    """uav2's ArduCopter process is killed (SIGKILL by its PID) while it flies its mission: the runner reports it
    lost, re-plans its unserved tasks onto uav1, which flies them (each within the task radius in uav1's own
    telemetry); every task is reached or reported unplaceable with a reason, none lost in silence. uav1 holds in
    BRAKE meanwhile: in LOITER, the link's hold until session 7, it sank to the ground on the SITL's low throttle
    (docs/mavlink.md, quirks)."""
    with ops_rig(sitl_fleet, tmp_path) as ops:
        fid = ops.fly(replan=True)
        ops.wait(lambda: all(v["phase"] == "airborne" for v in ops.flight(fid)["vehicles"].values()), 90,
                 "both airborne")
        victim = ops.fleet.vehicles[1]
        assert victim.pid is not None
        os.kill(victim.pid, signal.SIGKILL)
        left = [t for t in ROUTES["uav2"] if t not in ops.flight(fid)["vehicles"]["uav2"]["reached"]]
        assert left, "uav2 served its tasks before it was killed: nothing to re-plan"
        done, report = ops.end(fid, 200)
        events = [(e.get("uav"), e["kind"]) for e in done["events"]]
        assert ("uav2", "lost") in events, events
        assert report["replans"], (events, done["vehicles"])
        rp = report["replans"][0]
        assert rp["newly_dropped"] == ["uav2"], rp
        reached = {t for v in done["vehicles"].values() for t in v["reached"]}
        unplaceable = {u["task"]: u["reason"] for r in report["replans"] for u in r["unplaceable"]}
        assert all(unplaceable.values()), unplaceable
        all_tasks = {t.id for t in ops.mission.tasks}
        assert reached | set(unplaceable) == all_tasks, (reached, unplaceable, report["replans"])
        reassigned = {t for r in report["replans"] for t, u in r["reassigned"].items() if u == "uav1"}
        assert set(left) <= reassigned | set(unplaceable), (left, report["replans"])
        assert reassigned, json.dumps(report["replans"])
        # uav1 flew them: its own positions pass within the task radius of each task re-planned onto it
        ops.wait(lambda: not samples_of(ops.fleet.vehicles[0])[-1].airborne, 60, "uav1 down")
        flown = Flown.of(samples_of(ops.fleet.vehicles[0]), ops.mission)
        where = {t.id: np.asarray(t.position) for t in ops.mission.tasks}
        miss = {t: round(float(np.linalg.norm(flown.p - where[t], axis=1).min()), 2) for t in reassigned}
        assert all(m <= 3.0 for m in miss.values()), miss
        assert set(done["vehicles"]["uav1"]["reached"]) >= reassigned, done["vehicles"]["uav1"]
