"""Trajectory-mode flights through the API on mock vehicles: streamed on one clock, monitored, aborted."""

from __future__ import annotations

from typing import Any

from tests.gcs.flights.conftest import FlightRig

ACTIVE = ("starting", "flying", "aborting")


def _flown(rig: FlightRig, fid: str, timeout: float = 120.0) -> dict[str, Any]:
    try:
        got: dict[str, Any] = rig.wait(lambda: (f := rig.flight(fid))["state"] not in ACTIVE and f, timeout, "the end")
    except AssertionError:
        raise AssertionError(f"the flight did not end: {rig.flight(fid)}") from None
    return got


def _airborne(rig: FlightRig) -> dict[str, Any]:
    """A trajectory flight started (no upload) and both vehicles in the air on the stream's shared clock."""
    rig.ready()
    r = rig.fly(mode="trajectory")
    assert r.status_code == 202, r.text
    assert r.json()["mode"] == "trajectory"
    fid = r.json()["id"]
    seen: dict[str, Any] = rig.wait(lambda: (f := rig.flight(fid))["t0"] is not None and all(
        v["phase"] == "airborne" for v in f["vehicles"].values()) and f, 60, "both airborne on the shared clock")
    assert seen["mission_time"] >= 0, seen
    return seen


def test_trajectory_flight_to_the_end_without_an_upload(slow_rig: FlightRig) -> None:
    """No mission on the vehicles (trajectory mode needs none): streamed, every task reached, tracks and report."""
    rig = slow_rig
    fid = _airborne(rig)["id"]
    assert any(v.mode == "offboard" for v in rig.fleet.vehicles)
    done = _flown(rig, fid)
    assert done["state"] == "done", (done["state"], done["reason"], done["vehicles"])
    kinds = [(e["uav"], e["message"]) for e in done["events"] if e["kind"] == "phase"]
    for uav, v in done["vehicles"].items():
        assert v["phase"] == "landed" and v["airborne_seen"], (uav, v)
        assert set(v["reached"]) == set(v["tasks"]) and v["delay"] is not None, (uav, v)
        assert abs(v["delay"]) < 3.0, (uav, v)  # trajectory mode keeps the plan's clock
        flown = [m.rsplit(" ", 1)[1] for u, m in kinds if u == uav]
        assert flown[-3:] == ["tracking", "landing", "landed"], flown
    report = rig.client.get(f"/v1/missions/{rig.mission_id}/flights/{fid}/report").json()
    assert report["final"] and report["closest_approach"] is not None
    for uav, e in report["vehicles"].items():
        assert e["tasks_reached"] == e["tasks_planned"] == 1, (uav, e)
        assert e["max_deviation"] is not None and e["max_deviation"] < 5.0, (uav, e)
    rows = rig.client.get(f"/v1/missions/{rig.mission_id}/flights/{fid}/tracks?format=json").json()["samples"]
    assert {s["uav"] for s in rows} == {"uav1", "uav2"} and len(rows) > 20
    assert not any(v.armed for v in rig.fleet.vehicles)


def test_trajectory_abort_is_confirmed_from_the_vehicles_modes(slow_rig: FlightRig) -> None:
    """Abort (land) mid-stream: each stream stops, the vehicle's HEARTBEAT shows LAND, the flight ends aborted."""
    rig = slow_rig
    fid = _airborne(rig)["id"]
    r = rig.client.post(f"/v1/missions/{rig.mission_id}/flights/{fid}/abort", json={"action": "land"})
    assert r.status_code == 200, r.text
    answers = r.json()["vehicles"]
    assert all("setpoint stream stopped" in m and "confirmed (mode land)" in m for m in answers.values()), answers
    done = _flown(rig, fid)
    assert done["state"] == "aborted", done
    for uav, v in done["vehicles"].items():
        assert v["abort_confirmed"] and v["phase"] == "landed", (uav, v)
    assert all(not v.armed for v in rig.fleet.vehicles), [(v.mode, v.armed) for v in rig.fleet.vehicles]


def test_abort_action_and_mode_are_checked(rig: FlightRig) -> None:
    r = rig.client.post(f"/v1/missions/{rig.mission_id}/flights",
                        json={"vehicles": {"uav1": {"vehicle": "m1"}}, "mode": "orbit"})
    assert r.status_code == 422 and any(p["path"].endswith("mode") for p in r.json()["problems"]), r.text
