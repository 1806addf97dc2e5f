"""Upload requests: validation by path, per-vehicle state, no device paths unless allowed; metrics."""

from __future__ import annotations

import json
import time
from pathlib import Path

from fastapi.testclient import TestClient

from gcs.api.app import create_app
from tests.gcs.api.helpers import demo_mission, wait_for
from tests.gcs.api.standin import quick_plan
from tests.gcs.api.support import make_settings


def _planned(client: TestClient) -> str:
    mid: str = client.post("/v1/missions", json=demo_mission()).json()["id"]
    wait_for(client, mid, ("done",))
    return mid


def _wait_upload(client: TestClient, url: str, timeout: float = 20) -> dict[str, object]:
    deadline = time.monotonic() + timeout
    while True:
        body: dict[str, object] = client.get(url).json()
        if body["status"] in ("done", "failed"):
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.05)


def test_upload_reports_every_vehicle(client: TestClient) -> None:
    mid = _planned(client)
    uavs = [u["id"] for u in demo_mission()["fleet"]]
    vehicles = {u: {"url": f"udpout://127.0.0.1:{14540 + i}"} for i, u in enumerate(uavs)}
    r = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": vehicles})
    assert r.status_code == 202, r.text
    status = _wait_upload(client, r.json()["status_url"])
    assert status["status"] == "done"
    per = status["vehicles"]
    assert isinstance(per, dict) and set(per) == set(uavs)
    assert all(v["state"] == "verified" and v["items_verified"] == v["items_total"] > 0 for v in per.values())
    vehicles[uavs[0]] = {"url": "udpout://127.0.0.1:9"}
    second = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": vehicles}).json()
    bad = _wait_upload(client, second["status_url"])
    assert bad["status"] == "failed" and uavs[0] in str(bad["reason"])
    assert len(client.get(f"/v1/missions/{mid}/uploads").json()["items"]) == 2
    metrics = client.get("/metrics").text
    assert 'gcs_vehicle_uploads_total{result="verified"} 5.0' in metrics
    assert 'gcs_vehicle_uploads_total{result="failed"} 1.0' in metrics
    assert 'gcs_jobs{state="done"} 1.0' in metrics
    assert 'gcs_plan_stage_duration_seconds_count{stage="stage1"} 1.0' in metrics


def test_upload_request_problems_by_path(client: TestClient) -> None:
    mid = _planned(client)
    uavs = [u["id"] for u in demo_mission()["fleet"]]
    req = {"vehicles": {
        "ghost": {"url": "udpout://127.0.0.1:14540"},
        uavs[0]: {"url": "serial:///dev/ttyUSB0:57600"},
        uavs[1]: {"url": "udpout://127.0.0.1:14541", "signing_key": "nope"},
    }}
    r = client.post(f"/v1/missions/{mid}/uploads", json=req)
    assert r.status_code == 422
    kinds = {(p["path"], p["kind"]) for p in r.json()["problems"]}
    assert ("vehicles.ghost", "unknown_uav") in kinds
    assert (f"vehicles.{uavs[0]}.url", "not_allowed") in kinds
    assert (f"vehicles.{uavs[1]}.signing_key", "unknown_key") in kinds
    assert (f"vehicles.{uavs[2]}", "missing") in kinds
    r = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": {uavs[0]: {"url": "/etc/passwd"}}})
    assert r.status_code == 422 and r.json()["problems"][0]["path"].startswith("vehicles")


def test_upload_before_plan_is_409(client: TestClient) -> None:
    mid = client.post("/v1/missions", json=demo_mission("slow:5")).json()["id"]
    r = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": {"uav1": {"url": "udpout://127.0.0.1:1"}}})
    assert r.status_code == 409 and r.json()["error"] == "not_ready"


def test_signed_upload_by_key_reference_through_the_real_link(tmp_path: Path) -> None:
    """Real GCS link and mock vehicles with MAVLink 2 signing: the key is named, never sent; the vehicle
    whose key does not match fails alone, the others verify."""
    from planner.model import Mission
    from sitl_mocks.fleet import MockFleet
    from tests.support.plans import home_of

    key_a, key_b = bytes(range(32)), bytes(range(1, 33))
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None),
                             signing_keys={"fleet-a": key_a.hex()}, upload_timeout=3)
    uavs = [u["id"] for u in demo_mission()["fleet"]]
    keys = [key_a] * (len(uavs) - 1) + [key_b]
    with TestClient(create_app(settings, plan_fn=quick_plan)) as client, \
            MockFleet(len(uavs), "px4", signing_keys=keys,
                      home=home_of(Mission.model_validate(demo_mission()))) as fleet:
        mid = _planned(client)
        vehicles = {u: {"url": url, "system_id": sid, "autopilot": "px4", "signing_key": "fleet-a"}
                    for u, url, sid in zip(uavs, fleet.urls, fleet.system_ids, strict=True)}
        r = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": vehicles})
        assert r.status_code == 202, r.text
        assert key_a.hex() not in json.dumps(client.get(r.json()["status_url"]).json())
        st = _wait_upload(client, r.json()["status_url"], timeout=90)
    per = st["vehicles"]
    assert isinstance(per, dict)
    assert [per[u]["state"] for u in uavs[:-1]] == ["verified"] * (len(uavs) - 1), per
    assert per[uavs[-1]]["state"] == "no-link" and st["status"] == "failed", per
