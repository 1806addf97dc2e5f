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


def test_every_preflight_refusal_is_named(rig: FlightRig) -> None:
    """Armed, no GPS fix, home far from the depot, battery too low: each refused by its name; nothing arms."""
    rig.ready()
    rig.upload()
    a, b = rig.fleet.vehicles
    with a._lock:
        a.battery = 15.0
        a.gps_fix = 1
    with b._lock:
        b.home = (b.home[0] + 0.01, b.home[1], b.home[2])  # about 1.1 km north
        b.armed = True
    rig.wait(lambda: rig.vehicle("m2")["state"]["armed"] and rig.vehicle("m1")["state"]["gps_fix"] == 1
             and rig.vehicle("m1")["state"]["battery_remaining"] <= 15
             and abs(rig.vehicle("m2")["state"]["home"][0] - b.home[0]) < 1e-6, what="the faults seen")
    r = rig.fly()
    assert r.status_code == 409, r.text
    kinds = {(p["path"], p["kind"]) for p in r.json()["problems"]}
    assert kinds == {("vehicles.uav1", "battery_low"), ("vehicles.uav1", "no_gps_fix"),
                     ("vehicles.uav2", "home_far"), ("vehicles.uav2", "armed")}, kinds
    fid = r.headers["Location"].rsplit("/", 1)[1]
    assert rig.flight(fid)["state"] == "refused"
    assert not a.armed and a.mode != "mission"


def test_abort_all_is_confirmed_from_the_vehicles_modes(rig: FlightRig) -> None:
    """An abort mid-flight: every vehicle switches to RTL, confirmed by its own HEARTBEAT, then lands."""
    rig.ready()
    rig.upload()
    r = rig.fly()
    assert r.status_code == 202, r.text
    fid = r.json()["id"]
    rig.wait(lambda: all(v["phase"] == "airborne" for v in rig.flight(fid)["vehicles"].values()), 60, "airborne")
    r = rig.client.post(f"/v1/missions/{rig.mission_id}/flights/{fid}/abort", json={"action": "rtl"})
    assert r.status_code == 200, r.text
    assert all("confirmed (mode rtl)" in msg for msg in r.json()["vehicles"].values()), r.json()
    done = rig.wait(lambda: (f := rig.flight(fid))["state"] not in ("starting", "flying", "aborting") and f, 120,
                    "the landing")
    assert done["state"] == "aborted"
    assert all(v["abort_confirmed"] and v["phase"] == "landed" for v in done["vehicles"].values()), done


def test_unknown_vehicle_and_missing_uav_are_422(rig: FlightRig) -> None:
    r = rig.client.post(f"/v1/missions/{rig.mission_id}/flights",
                        json={"vehicles": {"uav1": {"vehicle": "nope"}}, "mode": "mission"})
    assert r.status_code == 422
    paths = {(p["path"], p["kind"]) for p in r.json()["problems"]}
    assert paths == {("vehicles.uav1.vehicle", "unknown"), ("vehicles.uav2", "missing")}


def test_registering_a_vehicle_outside_the_allowed_networks_is_refused(rig: FlightRig) -> None:
    r = rig.client.post("/v1/vehicles", json={"name": "evil", "url": "udpout://169.254.169.254:80"})
    assert r.status_code == 422 and r.json()["problems"][0]["path"] == "url"
    r = rig.client.post("/v1/vehicles", json={"name": "m1", "url": "udpout://127.0.0.1:9999"})
    assert r.status_code == 409
    r = rig.client.post("/v1/vehicles", json={"name": "spare", "url": "udpout://127.0.0.1:9999", "system_id": 7})
    assert r.status_code == 201, r.text
    assert r.json()["source"] == "registered"
    assert "spare" in [v["name"] for v in rig.client.get("/v1/vehicles").json()["items"]]


def test_a_lost_vehicle_is_replanned_onto_the_other(slow_rig: FlightRig) -> None:
    """uav2's link dies in the air: its task is re-planned onto uav1, uploaded and verified in flight, and flown."""
    slow_rig.ready()
    slow_rig.upload()
    r = slow_rig.fly(replan=True)
    assert r.status_code == 202, r.text
    fid = r.json()["id"]
    slow_rig.wait(lambda: all(v["phase"] == "airborne" for v in slow_rig.flight(fid)["vehicles"].values()), 60,
                  "both airborne")
    slow_rig.fleet.vehicles[1].stop()  # its process is gone: no more messages
    done = slow_rig.wait(lambda: (f := slow_rig.flight(fid))["state"] not in ("starting", "flying") and f, 180,
                         "the end")
    kinds = [e["kind"] for e in done["events"]]
    assert "lost" in kinds and "replanned" in kinds, done["events"]
    report = slow_rig.client.get(f"/v1/missions/{slow_rig.mission_id}/flights/{fid}/report").json()
    (rp,) = report["replans"]
    assert rp["uploads"] == {"uav1": "verified"} and rp["reassigned"] == {"near-north": "uav1"}, rp
    assert set(done["vehicles"]["uav1"]["reached"]) == {"near-east", "near-north"}, done["vehicles"]["uav1"]
    assert done["state"] == "done", (done["state"], done["reason"])
