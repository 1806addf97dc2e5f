"""Flights through the API on mock vehicles: the vehicles' live state, pre-flight refusals, a flight to the end."""

from __future__ import annotations

import csv
import io

from tests.gcs.flights.conftest import FlightRig


def test_vehicles_show_their_own_state(rig: FlightRig) -> None:
    """GET /v1/vehicles: each configured link with autopilot (from its HEARTBEAT), GPS, home, battery."""
    rig.ready()
    items = rig.client.get("/v1/vehicles").json()["items"]
    assert [v["name"] for v in items] == ["m1", "m2"]
    for v in items:
        assert v["autopilot"] == "px4" and v["autopilot_source"] == "heartbeat"
        assert v["state"]["armed"] is False and v["state"]["mode"]
        assert abs(v["state"]["home"][0] - rig.fleet.vehicles[0].home[0]) < 1e-6


def test_a_plan_not_uploaded_is_refused_by_name(rig: FlightRig) -> None:
    """Without the upload, every vehicle is refused 'not_uploaded' and nothing arms."""
    rig.ready()
    r = rig.fly()
    assert r.status_code == 409, r.text
    kinds = {(p["path"], p["kind"]) for p in r.json()["problems"]}
    assert kinds == {("vehicles.uav1", "not_uploaded"), ("vehicles.uav2", "not_uploaded")}
    assert not any(v.armed for v in rig.fleet.vehicles)


def test_mission_flight_to_the_end(rig: FlightRig) -> None:
    """Uploaded, started on one clock, monitored until both landed; every task reached; tracks exported."""
    rig.ready()
    rig.upload()
    r = rig.fly()
    assert r.status_code == 202, r.text
    fid = r.json()["id"]
    done = rig.wait(lambda: (f := rig.flight(fid))["state"] not in ("starting", "flying") and f, 120, "the flight")
    assert done["state"] == "done", done
    for uav, v in done["vehicles"].items():
        assert v["phase"] == "landed", (uav, v)
        assert set(v["reached"]) == set(v["tasks"]), (uav, v)
    report = rig.client.get(f"/v1/missions/{rig.mission_id}/flights/{fid}/report").json()
    assert report["final"] and report["closest_approach"] is not None
    assert all(e["tasks_reached"] == e["tasks_planned"] for e in report["vehicles"].values())
    text = rig.client.get(f"/v1/missions/{rig.mission_id}/flights/{fid}/tracks?format=csv").text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert {r["uav"] for r in rows} == {"uav1", "uav2"} and len(rows) > 20
    geo = rig.client.get(f"/v1/missions/{rig.mission_id}/flights/{fid}/tracks?format=geojson").json()
    assert len(geo["features"]) == 2
