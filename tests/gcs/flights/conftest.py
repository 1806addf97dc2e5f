"""A service with configured mock vehicles, the short two-UAV plan planned and uploaded through the API."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.settings import ConfiguredVehicle
from planner.model import Mission, Plan
from sitl_mocks.fleet import MockFleet
from sitl_mocks.vehicle import FlightParams
from tests.gcs.api.support import make_settings
from tests.gcs.flights.plans import short_mission_and_plan, short_plan_fn
from tests.support.plans import home_of
from tests.support.waiting import wait_for

SPEEDUP = 10.0


@dataclass
class FlightRig:
    client: TestClient
    fleet: MockFleet
    mission: Mission
    plan: Plan
    mission_id: str
    names: dict[str, str]  # uav -> vehicle name
    speedup: float = SPEEDUP

    def wait(self, predicate: Callable[[], Any], timeout: float = 30.0, what: str = "condition") -> Any:
        return wait_for(predicate, timeout, what)

    def vehicle(self, name: str) -> dict[str, Any]:
        r = self.client.get(f"/v1/vehicles/{name}")
        assert r.status_code == 200, r.text
        out: dict[str, Any] = r.json()
        return out

    def ready(self) -> None:
        """Every vehicle connected, with a GPS fix, a home and a battery level."""
        for name in self.names.values():
            self.wait(lambda n=name: (s := self.vehicle(n))["status"] == "connected" and s["state"]["home"]
                      and s["state"]["gps_fix"] == 3 and s["state"]["battery_remaining"] is not None,
                      what=f"{name} ready")

    def upload(self) -> None:
        body = {"vehicles": {u: {"vehicle": n} for u, n in self.names.items()}}
        r = self.client.post(f"/v1/missions/{self.mission_id}/uploads", json=body)
        assert r.status_code == 202, r.text
        url = r.json()["status_url"]
        got = self.wait(lambda: (j := self.client.get(url).json())["status"] in ("done", "failed") and j, 60,
                        "the upload")
        assert all(v["state"] == "verified" for v in got["vehicles"].values()), got

    def fly(self, **extra: Any) -> Any:
        body = {"vehicles": {u: {"vehicle": n} for u, n in self.names.items()}, "mode": "mission",
                "time_scale": self.speedup, **extra}
        return self.client.post(f"/v1/missions/{self.mission_id}/flights", json=body)

    def flight(self, fid: str) -> dict[str, Any]:
        r = self.client.get(f"/v1/missions/{self.mission_id}/flights/{fid}")
        assert r.status_code == 200, r.text
        out: dict[str, Any] = r.json()
        return out


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[FlightRig]:
    yield from _rig(tmp_path, SPEEDUP)


@pytest.fixture
def slow_rig(tmp_path: Path) -> Iterator[FlightRig]:
    """The rig at a 2x speed-up: time for a re-plan while the others are still in the air."""
    yield from _rig(tmp_path, 2.0)


def _rig(tmp_path: Path, speedup: float) -> Iterator[FlightRig]:
    mission, plan = short_mission_and_plan()
    # PX4's offboard-loss time of 1 s is 0.5 wall s at 2x: a thread stall of the shared test machine outlasted
    # it in CI (both vehicles left offboard at once); the watchdog's own test covers the failsafe
    flight = FlightParams(offboard_timeout=3.0)
    with MockFleet(2, "px4", speedup=speedup, home=home_of(mission), flight=flight) as fleet:
        names = {"uav1": "m1", "uav2": "m2"}
        vehicles = {n: ConfiguredVehicle(url=fleet.urls[i], system_id=fleet.system_ids[i])
                    for i, n in enumerate(names.values())}
        settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'gcs.sqlite3'}", None), vehicles=vehicles)
        app = create_app(settings, plan_fn=short_plan_fn)
        with TestClient(app) as client:
            body = mission.model_dump(mode="json", by_alias=True)
            r = client.post("/v1/missions", json=body)
            assert r.status_code == 202, r.text
            mid = r.json()["id"]
            rig = FlightRig(client, fleet, mission, plan, mid, names, speedup)
            rig.wait(lambda: client.get(f"/v1/missions/{mid}").json()["status"] == "done", 120, "the plan")
            yield rig
