"""A city-world plan uploaded to real ArduCopter and PX4 SITL and download-verified; the vehicles' real
capacity; a plan that does not fit; a vehicle whose home is not at the depot."""

from __future__ import annotations

import time
from typing import Any

import pytest

from gcs.mavlink.builder import BuildOptions
from gcs.mavlink.fence import DEFAULT_CAPACITY, FenceCapacity, FenceOptions
from gcs.mavlink.items import MissionType, compare_plans
from gcs.mavlink.protocol import MissionClient
from gcs.mavlink.transport import mavlink2, open_transport
from gcs.mavlink.upload import (
    UploadOptions,
    UploadState,
    VehicleLink,
    plans_for,
    upload_fleet,
)
from planner.model import Mission, Plan
from sitl_mocks.sitl import SitlFleet
from tests.sitl.conftest import FleetFactory
from tests.support.plans import home_of

pytestmark = pytest.mark.sitl

UAV = "uav01"
# the vehicles' true storage, seen on these builds (docs/mavlink.md "Real autopilots (SITL)")
MISSION_CAPACITY = {"ardupilot": 650, "px4": 10000}


def links(fleet: SitlFleet) -> dict[str, VehicleLink]:
    return {UAV: VehicleLink(fleet.urls[0], fleet.autopilot, system_id=fleet.system_ids[0])}


def client(fleet: SitlFleet, url: str | None = None) -> MissionClient:
    """A plain mission client of the fleet's first vehicle (at ``url``, e.g. through a proxy, if given)."""
    c = MissionClient(open_transport(url or fleet.urls[0]), fleet.system_ids[0])
    c.wait_heartbeat(20.0)
    return c


def held(fleet: SitlFleet, url: str | None = None,
         types: tuple[MissionType, ...] = (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
         ) -> dict[int, list[Any]]:
    """What the vehicle holds now, read back over a fresh link of its own."""
    c = client(fleet, url)
    try:
        return {t: c.download(t) for t in types}
    finally:
        c.transport.close()


def test_city_plan_uploads_and_verifies_mission_fence_rally_and_ceiling(
        autopilot: Any, sitl_fleet: FleetFactory, city: tuple[Mission, Plan]) -> None:
    mission, plan = city
    fleet = sitl_fleet(autopilot, home=home_of(mission))
    r = upload_fleet(plan, mission, links(fleet))[UAV]
    assert r.state is UploadState.VERIFIED, r.error
    assert r.parts == {"mission": "verified", "fence": "verified", "rally": "verified", "ceiling": "verified"}
    assert r.ceiling_verified and r.home_distance is not None and r.home_distance < 2.0
    # the fence was fitted: within the vehicle's real storage, the nearest obstacles first, the rest named
    cap = DEFAULT_CAPACITY[autopilot]
    assert 0 < r.fence_items <= cap.items
    unfenced = [d for d in r.fence_decisions if not d.fenced]
    assert any("left unfenced" in d.reason for d in unfenced), "31 obstacles do not all fit either vehicle"
    assert sum(d.fenced for d in r.fence_decisions) >= 15
    # what the vehicle holds, read back independently, is the plan under its autopilot's rules
    vp = plans_for(plan, mission, UAV, autopilot, UploadOptions())
    now = held(fleet)
    assert compare_plans(vp.built.items, now[MissionType.MISSION], autopilot) is None
    assert compare_plans(vp.fence, now[MissionType.FENCE], autopilot) is None
    assert compare_plans(vp.rally, now[MissionType.RALLY], autopilot) is None
    c = client(fleet)
    try:
        assert vp.ceiling is not None
        value, _ = c.read_param(vp.ceiling[0], autopilot == "px4")
        assert value == pytest.approx(vp.ceiling[1])
    finally:
        c.transport.close()


def _largest_count(c: MissionClient, mission_type: int, guess: int) -> int:
    """The largest MISSION_COUNT the vehicle starts a transfer for (each probe cancelled at once).

    Every answer within 1 s of a probe is read: on a loaded machine the previous probe's last
    MISSION_REQUEST can arrive after its cancel, ahead of this probe's NO_SPACE."""
    kinds = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"})

    def answers(window: float) -> list[Any]:
        got, deadline = [], time.monotonic() + window
        while time.monotonic() < deadline:
            msg = c.next_message(kinds, 0.3)
            if msg is not None:
                got.append(msg)
        return got

    def accepted(n: int) -> bool:
        c._send(mavlink2.MAVLink_mission_count_message(c.target_system, c.target_component, n, mission_type))
        got = answers(1.0)
        assert got, f"no answer to MISSION_COUNT {n}"
        if any(m.get_type() == "MISSION_ACK" and m.type == 4 for m in got):
            return False
        # a later ACK may be the vehicle's own timeout of the transfer it started (sim time runs 5x)
        assert got[0].get_type() != "MISSION_ACK", f"MISSION_COUNT {n} refused with {got[0].type}, not NO_SPACE"
        c._send(mavlink2.MAVLink_mission_ack_message(c.target_system, c.target_component, 15, mission_type))
        answers(1.0)
        return True

    assert accepted(guess) and not accepted(guess + 1)
    return guess


def test_the_vehicles_real_capacity_is_the_one_the_fence_is_fitted_to(
        autopilot: Any, sitl_fleet: FleetFactory, city: tuple[Mission, Plan]) -> None:
    mission, _ = city
    fleet = sitl_fleet(autopilot, home=home_of(mission))
    cap = DEFAULT_CAPACITY[autopilot]
    c = client(fleet)
    try:
        assert _largest_count(c, MissionType.FENCE, cap.items) == cap.items
        assert _largest_count(c, MissionType.RALLY, cap.rally_items) == cap.rally_items
        assert _largest_count(c, MissionType.MISSION, MISSION_CAPACITY[autopilot]) == MISSION_CAPACITY[autopilot]
    finally:
        c.transport.close()


def test_a_fence_the_vehicle_refuses_is_cleared_and_a_mission_too_large_is_refused_before_writing(
        autopilot: Any, sitl_fleet: FleetFactory, city: tuple[Mission, Plan]) -> None:
    mission, plan = city
    fleet = sitl_fleet(autopilot, home=home_of(mission))
    first = upload_fleet(plan, mission, links(fleet))[UAV]
    assert first.state is UploadState.VERIFIED, first.error
    before = held(fleet)
    assert before[MissionType.FENCE]

    # a vehicle configured with more fence room than it has: it refuses the fence, the mission still
    # verifies, and its old fence (which would contradict nothing now, but might the next plan) is cleared
    roomy = FenceOptions(capacity=FenceCapacity(items=200, storage_bytes=None, rally_items=1))
    r = upload_fleet(plan, mission, links(fleet), UploadOptions(fence_options=roomy))[UAV]
    assert r.state is UploadState.VERIFIED, r.error
    assert r.parts["mission"] == "verified" and r.parts["rally"] == "verified"
    assert r.parts["fence"].startswith("refused by the vehicle") and "read back empty" in r.parts["fence"]
    assert held(fleet)[MissionType.FENCE] == []

    # a mission over the vehicle's limit is refused with the numbers, before anything is written
    small = UploadOptions(build=BuildOptions(item_limit=10))
    r = upload_fleet(plan, mission, links(fleet), small)[UAV]
    assert r.state is UploadState.REFUSED and r.items_sent == 0
    assert f"needs {first.mission_items} items" in (r.error or "") and "at most 10" in (r.error or "")
    assert compare_plans(before[MissionType.MISSION], held(fleet)[MissionType.MISSION], autopilot) is None


def _away(home: tuple[float, float, float], north_m: float) -> tuple[float, float, float]:
    return home[0] + north_m / 111_195.0, home[1], home[2]


def _nothing_written(autopilot: str, now: dict[int, list[Any]]) -> None:
    assert len(now[MissionType.MISSION]) == (1 if autopilot == "ardupilot" else 0)  # ArduPilot: home only
    assert now[MissionType.FENCE] == [] and now[MissionType.RALLY] == []


def test_a_vehicle_whose_home_is_not_at_the_depot_is_refused_before_anything_is_written(
        autopilot: Any, sitl_fleet: FleetFactory, city: tuple[Mission, Plan]) -> None:
    mission, plan = city
    fleet = sitl_fleet(autopilot, home=_away(home_of(mission), 500.0))
    r = upload_fleet(plan, mission, links(fleet))[UAV]
    assert r.state is UploadState.REFUSED and r.items_sent == 0
    assert r.home_distance == pytest.approx(500.0, abs=5.0)
    assert "m from the plan's depot (limit 20 m)" in (r.error or "") and "nothing was written" in (r.error or "")
    _nothing_written(autopilot, held(fleet))
    # the limit is a setting: a looser one lets the same vehicle take the plan
    loose = upload_fleet(plan, mission, links(fleet), UploadOptions(home_limit=600.0))[UAV]
    assert loose.state is UploadState.VERIFIED, loose.error
