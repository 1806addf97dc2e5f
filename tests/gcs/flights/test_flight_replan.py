"""Re-planning in a flight through the API, on mock vehicles: no unserved task of a dropped vehicle is lost
unless a re-plan reports it unplaceable with its reason, whatever the re-plan's uploads do."""

from __future__ import annotations

import time
from typing import Any

from tests.gcs.flights.conftest import FlightRig


def _fly_both_airborne(rig: FlightRig) -> str:
    rig.ready()
    rig.upload()
    r = rig.fly(replan=True)
    assert r.status_code == 202, r.text
    fid: str = r.json()["id"]
    rig.wait(lambda: all(v["phase"] == "airborne" for v in rig.flight(fid)["vehicles"].values()), 60,
             "both airborne")
    return fid


def _end(rig: FlightRig, fid: str) -> tuple[dict[str, Any], dict[str, Any]]:
    done = rig.wait(lambda: (f := rig.flight(fid))["state"] not in ("starting", "flying", "aborting") and f, 180,
                    "the end")
    report = rig.client.get(f"/v1/missions/{rig.mission_id}/flights/{fid}/report").json()
    return done, report


def _accounted(report: dict[str, Any], done: dict[str, Any]) -> set[str]:
    """Tasks some vehicle reached or some re-plan reported unplaceable."""
    reached = {t for v in done["vehicles"].values() for t in v["reached"]}
    return reached | {u["task"] for r in report["replans"] for u in r["unplaceable"]}


def test_a_refused_switch_reports_the_task_it_would_have_flown(slow_rig: FlightRig) -> None:
    """uav2 dies in the air; its task is re-planned onto uav1, whose vehicle refuses the new mission (no space):
    the re-plan reports near-north unplaceable naming uav1's refusal (before: 'reassigned' and lost in silence),
    uav1 keeps flying its own plan, and uav2's report lists the task it left."""
    fid = _fly_both_airborne(slow_rig)
    first = slow_rig.fleet.vehicles[0]
    first.faults.item_limit = len(first.stored())  # the bigger re-planned mission is refused with NO_SPACE
    slow_rig.fleet.vehicles[1].stop()
    done, report = _end(slow_rig, fid)
    (rp,) = report["replans"]
    assert rp["uploads"]["uav1"] != "verified", rp
    assert [u["task"] for u in rp["unplaceable"]] == ["near-north"] and rp["reassigned"] == {}, rp
    assert "uav1" in rp["unplaceable"][0]["reason"] and "switched" in rp["unplaceable"][0]["reason"], rp
    assert rp["newly_dropped"] == ["uav2"] and rp["orphaned"] == ["near-north"], rp
    assert done["vehicles"]["uav1"]["tasks"] == ["near-east"], done["vehicles"]["uav1"]
    assert report["dropped"] == {"uav2": ["near-north"]}, report["dropped"]
    assert _accounted(report, done) == {"near-east", "near-north"}


def test_a_vehicle_dropped_again_loses_nothing_and_its_record_says_so(slow_rig: FlightRig) -> None:
    """uav2 is aborted with re-plan twice (the second time nothing of it is left to re-place): one re-plan puts
    near-north on uav1, the other says it had nothing new; near-north is flown by uav1, the flight is done."""
    fid = _fly_both_airborne(slow_rig)
    for _ in range(2):
        r = slow_rig.client.post(f"/v1/missions/{slow_rig.mission_id}/flights/{fid}/abort",
                                 json={"vehicles": ["uav2"], "action": "rtl", "replan": True})
        assert r.status_code == 200, r.text
    done, report = _end(slow_rig, fid)
    records = report["replans"]
    assert [r["newly_dropped"] for r in records] == [["uav2"]], records
    (rp,) = records
    assert rp["orphaned"] == ["near-north"] and rp["reassigned"] == {"near-north": "uav1"}, rp
    assert set(done["vehicles"]["uav1"]["reached"]) == {"near-east", "near-north"}, (done["vehicles"]["uav1"], rp)
    assert done["state"] == "done", (done["state"], done["reason"])


def test_a_dropped_vehicle_heard_again_is_sent_home(slow_rig: FlightRig) -> None:
    """uav2's link is silent past lost_after, then back: its task was re-planned onto uav1 meanwhile, so the
    GCS sends uav2 home (RTL) instead of leaving it on its old route, which uav1's deconfliction left out."""
    fid = _fly_both_airborne(slow_rig)
    second = slow_rig.fleet.vehicles[1]
    second.port.silent_until = time.monotonic() + 30.0  # nothing in or out
    slow_rig.wait(lambda: any(e["kind"] == "lost" for e in slow_rig.flight(fid)["events"]), 30, "uav2 lost")
    second.port.silent_until = 0.0
    slow_rig.wait(lambda: any(e["kind"] == "recalled" for e in slow_rig.flight(fid)["events"]), 30, "the recall")
    slow_rig.wait(lambda: second.mode in ("rtl", "land") or not second.armed, 30, "uav2 going home")
    done, report = _end(slow_rig, fid)
    assert _accounted(report, done) == {"near-east", "near-north"}, (report["replans"], done["vehicles"])
