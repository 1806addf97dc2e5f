"""End to end through the API with the real pipeline and the real GCS link: POST the demo mission,
follow its events to done, fetch the plan, upload it to a mock fleet, every vehicle verified;
on SQLite and on PostgreSQL."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.settings import ServiceSettings
from planner.model import Plan
from planner.scenarios import generate
from tests.gcs.api.support import postgres_or_skip


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.slow)])
def settings(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[ServiceSettings]:
    common = {"path_db_dir": tmp_path / "pathdb"}
    if request.param == "sqlite":
        yield ServiceSettings(database_url=f"sqlite:///{tmp_path / 'gcs.sqlite3'}", **common)
        return
    url = postgres_or_skip()
    schema = f"e2e_{uuid.uuid4().hex[:12]}"
    yield ServiceSettings(database_url=url, database_schema=schema, **common)
    import psycopg

    with psycopg.connect(url.replace("+psycopg", ""), autocommit=True) as conn:
        conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


def test_demo_mission_planned_and_uploaded_verified(settings: ServiceSettings) -> None:
    from sitl_mocks.fleet import MockFleet
    from tests.support.plans import home_of

    mission = generate("demo", 1)
    body = mission.model_dump(mode="json", by_alias=True)
    with TestClient(create_app(settings)) as client, \
            MockFleet(len(mission.fleet), "px4", home=home_of(mission)) as fleet:
        r = client.post("/v1/missions", json=body, headers={"Idempotency-Key": "e2e-demo"})
        assert r.status_code == 202, r.text
        mid = r.json()["id"]
        events: list[dict[str, Any]] = []
        with client.stream("GET", f"/v1/missions/{mid}/events") as stream:
            for line in stream.iter_lines():
                if line.startswith("data:"):
                    events.append(json.loads(line[5:]))
        assert events[-1]["status"] == "done", events[-1]
        assert {e["stage"] for e in events if e.get("stage")} <= {1, 2, 3}
        plan = Plan.model_validate(client.get(f"/v1/missions/{mid}/plan").json())
        assigned = sorted(t for u in plan.uavs for t in u.tasks)
        unassigned = sorted(str(u.task) for u in plan.unassigned)
        assert sorted(assigned + unassigned) == sorted(t.id for t in mission.tasks)
        assert any(u.trajectory is not None and len(u.trajectory.t) > 10 for u in plan.uavs)
        vehicles = {u.id: {"url": url, "system_id": sid, "autopilot": "px4"}
                    for u, url, sid in zip(mission.fleet, fleet.urls, fleet.system_ids, strict=True)}
        up = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": vehicles})
        assert up.status_code == 202, up.text
        deadline = time.monotonic() + 120
        while (st := client.get(up.json()["status_url"]).json())["status"] not in ("done", "failed"):
            assert time.monotonic() < deadline, st
            time.sleep(0.2)
        assert st["status"] == "done", st["vehicles"]
        assert set(st["vehicles"]) == set(vehicles)
        flying = {u.uav for u in plan.uavs if u.tasks}
        assert flying
        for uav, v in st["vehicles"].items():
            if uav in flying:
                assert v["state"] == "verified" and v["items_verified"] == v["items_total"] > 0, (uav, v)
                # each part's result, as gcs upload reports it: the mission verified, the rest verified or
                # skipped with the reason
                assert v["parts"]["mission"] == {"state": "verified", "reason": None}, (uav, v["parts"])
                for name, part in v["parts"].items():
                    assert part["state"] in ("verified", "skipped"), (uav, name, part)
                    assert (part["reason"] is None) == (part["state"] == "verified"), (uav, name, part)
                assert {"fence", "rally"} <= set(v["parts"]), (uav, v["parts"])
            else:  # a UAV the plan leaves on the ground gets nothing
                assert v["state"] == "idle" and v["items_sent"] == 0 and v["parts"] == {}, (uav, v)
        metrics = client.get("/metrics").text
        assert 'gcs_jobs{state="done"} 1.0' in metrics
        assert f'gcs_vehicle_uploads_total{{result="verified"}} {float(len(flying))}' in metrics
        one = sorted(flying)[0]
        qgc = client.get(f"/v1/missions/{mid}/export", params={"format": "qgc-plan", "uav": one})
        assert qgc.status_code == 200 and qgc.json()["fileType"] == "Plan"
        wpl = client.get(f"/v1/missions/{mid}/export", params={"format": "wpl", "uav": one})
        assert wpl.status_code == 200 and wpl.text.startswith("QGC WPL 110")
        geo = client.get(f"/v1/missions/{mid}/export", params={"format": "geojson"})
        assert geo.json()["type"] == "FeatureCollection"
        csv = client.get(f"/v1/missions/{mid}/export", params={"format": "csv"})
        assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
        need_uav = client.get(f"/v1/missions/{mid}/export", params={"format": "wpl"})
        assert need_uav.status_code == 422 and need_uav.json()["problems"][0]["path"] == "query:uav"
