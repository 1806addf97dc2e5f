"""POST / GET / DELETE of missions, plans and events, with the stand-in planner (job machinery, not plans)."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi.testclient import TestClient

from gcs.api.app import create_app
from planner.model import Plan
from tests.gcs.api.helpers import demo_mission, wait_for
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import make_settings


def test_post_follow_events_and_fetch_plan(client: TestClient) -> None:
    r = client.post("/v1/missions", json=demo_mission())
    assert r.status_code == 202, r.text
    acc = r.json()
    assert acc["status"] == "queued" and r.headers["location"] == acc["status_url"] == f"/v1/missions/{acc['id']}"
    events = []
    with client.stream("GET", f"/v1/missions/{acc['id']}/events") as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        for line in stream.iter_lines():
            if line.startswith("data:"):
                events.append(json.loads(line[5:]))
    assert events[-1]["status"] == "done", events[-1]["reason"]
    states = [e["status"] for e in events]
    assert states[0] in ("queued", "planning")
    stages = {e["stage"] for e in events if e["status"] == "planning" and e["stage"] is not None}
    assert stages <= {1, 2, 3}
    plan = Plan.model_validate(client.get(acc["links"]["plan"]).json())
    assert sorted(t for u in plan.uavs for t in u.tasks) == sorted(t["id"] for t in demo_mission()["tasks"])
    listed = client.get("/v1/missions").json()
    assert listed["total"] == 1 and listed["items"][0]["id"] == acc["id"]
    assert client.get(f"/v1/missions/{acc['id']}/mission").json()["name"] == demo_mission()["name"]


def test_progress_reports_stage_and_fraction(client: TestClient) -> None:
    mid = client.post("/v1/missions", json=demo_mission("slow:1.5")).json()["id"]
    seen = wait_for(client, mid, ("planning",))
    while seen["status"] == "planning" and seen["progress"] is None:
        seen = client.get(f"/v1/missions/{mid}").json()
    if seen["status"] == "planning":
        assert seen["stage"] in (1, 2, 3) and seen["stage_name"] == f"stage{seen['stage']}"
        assert 0 <= seen["progress"]["fraction"] <= 1 and seen["progress"]["total"] == 10
    done = wait_for(client, mid, ("done",))
    assert set(done["stage_seconds"]) == {"stage1", "stage2", "stage3"}


def test_invalid_mission_lists_every_problem_by_path(client: TestClient) -> None:
    bad = demo_mission()
    bad["tasks"][0]["position"] = [5000.0, 0.0, 10.0]
    bad["fleet"][0]["max_speed"] = -1
    del bad["depot"]
    r = client.post("/v1/missions", json=bad)
    assert r.status_code == 422
    body = r.json()
    assert body["error"] == "invalid_mission"
    paths = {p["path"] for p in body["problems"]}
    assert {"depot", "fleet[0].max_speed"} <= paths, paths
    for text in (b"{not json", b"[]", b""):
        r = client.post("/v1/missions", content=text, headers={"content-type": "application/json"})
        assert r.status_code == 422 and r.json()["problems"], r.text
    assert client.get("/v1/missions").json()["total"] == 0


def test_idempotency_key_returns_the_same_mission(client: TestClient) -> None:
    h = {"Idempotency-Key": "op-42"}
    a = client.post("/v1/missions", json=demo_mission(), headers=h)
    b = client.post("/v1/missions", json=demo_mission(), headers=h)
    assert a.status_code == b.status_code == 202
    assert a.json()["id"] == b.json()["id"] and b.headers["idempotent-replayed"] == "true"
    c = client.post("/v1/missions", json=demo_mission("other"), headers=h)
    assert c.status_code == 409 and c.json()["error"] == "idempotency_conflict"
    assert client.post("/v1/missions", json=demo_mission()).json()["id"] != a.json()["id"]
    assert client.get("/v1/missions").json()["total"] == 2


def test_cancel_running_and_queued(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None), plan_workers=1)
    with TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)) as client:
        running = client.post("/v1/missions", json=demo_mission("slow:30")).json()["id"]
        queued = client.post("/v1/missions", json=demo_mission("slow:30", seed=2)).json()["id"]
        wait_for(client, running, ("planning",))
        r = client.delete(f"/v1/missions/{queued}")
        assert r.status_code == 202 and r.json()["status"] == "cancelled"
        assert client.delete(f"/v1/missions/{running}").status_code == 202
        end = wait_for(client, running, ("cancelled", "failed", "done"), timeout=20)
        assert end["status"] == "cancelled" and "cancel" in end["reason"]
        assert client.get(f"/v1/missions/{running}/plan").status_code == 409
        # a plan that never reports progress is terminated after the grace period
        stuck = client.post("/v1/missions", json=demo_mission("ignore-cancel")).json()["id"]
        assert client.delete(f"/v1/missions/{stuck}").status_code in (202, 409)


def test_failed_plan_has_a_reason(client: TestClient) -> None:
    mid = client.post("/v1/missions", json=demo_mission("crash")).json()["id"]
    end = wait_for(client, mid, ("failed",))
    assert "stand-in planner asked to crash" in end["reason"]
    r = client.get(f"/v1/missions/{mid}/plan")
    assert r.status_code == 409 and "failed" in r.json()["message"]
    assert client.delete(f"/v1/missions/{mid}").status_code == 409


def test_queue_full_is_429(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None), plan_workers=1, queue_limit=2)
    with TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)) as client:
        codes = [client.post("/v1/missions", json=demo_mission("slow:20", seed=s)).status_code for s in range(1, 6)]
        assert codes.count(202) in (2, 3) and codes[-1] == 429, codes
        r = client.post("/v1/missions", json=demo_mission("slow:20", seed=9))
        assert r.json()["error"] == "queue_full" and int(r.headers["retry-after"]) > 0


def test_unknown_ids_are_404_json(client: TestClient) -> None:
    for path in ("", "/plan", "/events", "/export?format=csv", "/uploads", "/figure"):
        r = client.get(f"/v1/missions/{'0' * 32}{path}")
        assert r.status_code == 404 and r.json()["error"] == "not_found", (path, r.text)
    r = client.get("/v1/missions/not-an-id")
    assert r.status_code == 422 and r.json()["problems"][0]["path"] == "path:mission_id"


def test_idempotent_replay_returns_the_original_202_body(client: TestClient) -> None:
    """docs/service.md: a retry gets the original 202 body, even after the mission finished."""
    h = {"Idempotency-Key": "replay-after-done"}
    first = client.post("/v1/missions", json=demo_mission(), headers=h)
    assert first.status_code == 202 and "idempotent-replayed" not in first.headers
    wait_for(client, first.json()["id"], ("done",))
    again = client.post("/v1/missions", json=demo_mission(), headers=h)
    assert again.status_code == 202 and again.headers["idempotent-replayed"] == "true"
    assert again.json() == first.json() and again.headers["location"] == first.headers["location"]


def test_a_5000_digit_integer_is_refused_without_pythons_hint(client: TestClient) -> None:
    text = json.dumps(demo_mission()).replace('"service_time": 8.0', '"service_time": ' + "9" * 5000, 1)
    assert "9" * 5000 in text
    r = client.post("/v1/missions", content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    body = r.json()
    assert "set_int_max_str_digits" not in r.text and "sys." not in r.text, body
    problem = body["problems"][0]
    assert problem["kind"] == "too_large" and "5000 digits" in problem["message"], body
