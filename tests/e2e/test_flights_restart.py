"""kill -9 of the service during a mission-mode flight: the restarted service resumes monitoring, re-arms nothing,
restarts no mission from item 0, and the flight ends with every task accounted for.

The mock vehicles run in this test's process (they keep flying while the service is dead); the service is
a real separate process (uvicorn) on 127.0.0.1 with the vehicles configured through GCS_VEHICLES.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from sitl_mocks.fleet import MockFleet
from tests.e2e.test_service_restart import Service
from tests.gcs.flights.plans import short_mission_and_plan
from tests.support.plans import home_of
from tests.support.waiting import wait_for

LAUNCHER = """
import uvicorn
from tests.gcs.flights.plans import short_plan_fn
from gcs.api.app import create_app
from gcs.settings import ServiceSettings
uvicorn.run(create_app(ServiceSettings(), plan_fn=short_plan_fn), host="127.0.0.1", port={port}, log_level="warning")
"""


def _wait(predicate: Any, timeout: float, what: str) -> Any:
    return wait_for(predicate, timeout, what, poll=0.2)


def test_kill9_mid_flight_resumes_monitoring_only(tmp_path: Path, monkeypatch: Any) -> None:
    """The flight survives a kill -9: one arming per vehicle, mission item never back to 0, flight done."""
    import tests.e2e.test_service_restart as restart

    monkeypatch.setattr(restart, "LAUNCHER", LAUNCHER)
    mission, _ = short_mission_and_plan()
    with MockFleet(2, "px4", speedup=3.0, home=home_of(mission)) as fleet:
        names = {"uav1": "m1", "uav2": "m2"}
        env = {"GCS_VEHICLES": json.dumps({n: {"url": fleet.urls[i], "system_id": fleet.system_ids[i]}
                                           for i, n in enumerate(names.values())}),
               "GCS_LEASE_SECONDS": "4", "GCS_HEARTBEAT_SECONDS": "1"}
        db = tmp_path / "gcs.sqlite3"
        svc = Service(tmp_path, db, env)
        try:
            r = svc.http.post("/v1/missions", json=mission.model_dump(mode="json", by_alias=True))
            mid = r.json()["id"]
            svc.wait(mid, ("done",), 120)
            _wait(lambda: all(v["status"] == "connected" and v["state"]["home"] and v["state"]["gps_fix"] == 3
                              for v in svc.http.get("/v1/vehicles").json()["items"]), 60, "vehicles ready")
            r = svc.http.post(f"/v1/missions/{mid}/uploads", json={"vehicles": {u: {"vehicle": n}
                                                                                 for u, n in names.items()}})
            up = r.json()["status_url"]
            got = _wait(lambda: (j := svc.http.get(up).json())["status"] in ("done", "failed") and j, 60, "upload")
            assert got["status"] == "done", got
            r = svc.http.post(f"/v1/missions/{mid}/flights", json={
                "vehicles": {u: {"vehicle": n} for u, n in names.items()}, "mode": "mission", "time_scale": 3.0})
            assert r.status_code == 202, r.text
            fid = r.json()["id"]
            url = f"/v1/missions/{mid}/flights/{fid}"
            _wait(lambda: all(v["phase"] == "airborne" for v in svc.http.get(url).json()["vehicles"].values()),
                  60, "airborne")
            svc.kill9()
            time.sleep(1.0)  # the vehicles fly on without a ground station
            svc = Service(tmp_path, db, env)
            try:
                done = _wait(lambda: (f := svc.http.get(url).json())["state"] not in ("starting", "flying") and f,
                             120, "the resumed flight to end")
            except AssertionError:
                raise AssertionError(svc.http.get(url).json()) from None
        finally:
            svc.stop()
        assert done["state"] == "done", (done["reason"], done["vehicles"], done["events"])
        assert any(e["kind"] == "resumed" for e in done["events"]), done["events"]
        for i, v in enumerate(fleet.vehicles):
            armings = [e for _, e in v.events if e == "armed"]
            assert len(armings) == 1, v.events
            log = fleet.telemetry(i)
            seqs = [s.current for s in log if s.mode == "mission"]
            first = next(k for k, c in enumerate(seqs) if c > 0)
            assert min(seqs[first:]) > 0, "the mission went back to item 0"
        for uav, v in done["vehicles"].items():
            assert v["phase"] == "landed" and set(v["reached"]) == set(v["tasks"]), (uav, v)
