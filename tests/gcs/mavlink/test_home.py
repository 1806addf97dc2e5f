"""The upload refuses a vehicle whose home is not at the plan's depot, before writing anything (the mock
reports its home like the real stacks; tests/sitl/test_upload.py does the same against ArduCopter and PX4)."""

from __future__ import annotations

from typing import Any

import pytest

from gcs.mavlink.items import MissionType
from gcs.mavlink.upload import UploadOptions, UploadState, home_distance, upload_fleet
from planner.model import Mission, Plan
from sitl_mocks.fleet import MockFleet
from tests.support.links import vehicle_links
from tests.support.plans import home_of

UAV = "uav1"


def test_home_distance_is_horizontal_metres() -> None:
    depot = (47.397742, 8.545594, 488.0)
    assert home_distance((47.397742 + 500 / 111_195.0, 8.545594, 300.0), depot) == pytest.approx(500.0, abs=1.0)
    assert home_distance(depot, depot) == 0.0


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_a_mock_whose_home_is_away_from_the_depot_is_refused_before_writing(
        personality: Any, plan: Plan, mission: Mission) -> None:
    home = home_of(mission)
    away = (home[0] + 500 / 111_195.0, home[1], home[2])
    with MockFleet(1, personality, home=away) as fleet:
        link = vehicle_links(fleet, [UAV])[UAV]
        before = [fleet.vehicles[0].stored(t) for t in (MissionType.MISSION, MissionType.FENCE)]
        r = upload_fleet(plan, mission, {UAV: link})[UAV]
        assert r.state is UploadState.REFUSED and r.items_sent == 0
        assert r.home_distance == pytest.approx(500.0, abs=1.0)
        assert "500 m from the plan's depot (limit 20 m)" in (r.error or "")
        # nothing written: a fresh vehicle's own plans (ArduPilot's home-only mission) untouched
        assert [fleet.vehicles[0].stored(t) for t in (MissionType.MISSION, MissionType.FENCE)] == before
        assert len(before[0]) == (1 if personality == "ardupilot" else 0) and before[1] == []
        assert upload_fleet(plan, mission, {UAV: link}, UploadOptions(home_limit=600.0))[UAV].ok


def test_without_the_check_the_far_vehicle_takes_the_plan(plan: Plan, mission: Mission) -> None:
    home = home_of(mission)
    with MockFleet(1, "px4", home=(home[0] + 0.01, home[1], home[2])) as fleet:
        link = vehicle_links(fleet, [UAV])[UAV]
        r = upload_fleet(plan, mission, {UAV: link}, UploadOptions(home_limit=None))[UAV]
        assert r.ok and r.home is None and r.home_distance is None


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_relative_altitudes_need_the_home_at_the_depots_altitude(
        personality: Any, plan: Plan, mission: Mission) -> None:
    """A home 40 m above the depot (a rooftop launch, a wrong baro) would shift every relative waypoint by
    40 m: refused before writing; AMSL altitudes do not depend on the home and go through."""
    from gcs.mavlink.builder import BuildOptions
    from gcs.mavlink.geodesy import AltitudeFrame

    home = home_of(mission)
    with MockFleet(1, personality, home=(home[0], home[1], home[2] + 40.0)) as fleet:
        link = vehicle_links(fleet, [UAV])[UAV]
        before = fleet.vehicles[0].stored(MissionType.MISSION)  # a fresh ArduPilot holds its home
        r = upload_fleet(plan, mission, {UAV: link})[UAV]
        assert r.state is UploadState.REFUSED and r.items_sent == 0
        assert "(+40.0 m, limit 10 m)" in (r.error or "") and "--amsl" in (r.error or "")
        assert fleet.vehicles[0].stored(MissionType.MISSION) == before
        amsl = UploadOptions(build=BuildOptions(altitude_frame=AltitudeFrame.AMSL))
        ok = upload_fleet(plan, mission, {UAV: link}, amsl)[UAV]
        assert ok.ok and any("altitudes are AMSL" in n for n in ok.notes)
        assert upload_fleet(plan, mission, {UAV: link}, UploadOptions(home_alt_limit=50.0))[UAV].ok
