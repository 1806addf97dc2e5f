"""Mission mode on the real autopilots, judged from the vehicle's own telemetry (issue 12).

Every task within 2 m, every airborne sample within 3 m of the planned trajectory's path, the flown
track outside the margin-inflated obstacles and at least half the margin from the real ones, and
take-off to touchdown within 10 % of the plan's duration.
"""

from __future__ import annotations

import json

import pytest

from sitl_mocks.sitl import Autopilot
from tests.sitl.conftest import ARTIFACTS, SPEEDUP, FleetFactory
from tests.sitl.flying import city_mission, fly_mission
from tests.support.plans import home_of

FIRST_INSTANCE = 10  # this branch's SITL instances and ports (TEAM.md): 10-19, 14700-14799
BASE_PORT = 14700


@pytest.mark.timeout(900)
def test_mission_mode_flies_the_plan(autopilot: Autopilot, sitl_fleet: FleetFactory) -> None:
    mission = city_mission(autopilot)
    home = home_of(mission)
    fleet = sitl_fleet(autopilot, 1, home=home, first_instance=FIRST_INSTANCE, base_port=BASE_PORT)
    got = fly_mission(fleet, mission, autopilot, SPEEDUP, BASE_PORT)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"flight_mission_{autopilot}.json").write_text(json.dumps(got, indent=2))
    assert max(got["task_miss_m"].values()) <= 2.0, got
    assert got["land_miss_m"] <= 1.0, got  # down on the pad (PX4: NAV_ACC_RAD, builder.navigation_parameters)
    assert got["min_clearance_m"] >= mission.safety_margin / 2, got  # at least half the margin from the obstacles
    misses = [f"max deviation {got['max_deviation_m']} m > 3 m"] if got["max_deviation_m"] > 3.0 else []
    if got["min_clearance_m"] < mission.safety_margin:
        misses.append(f"{mission.safety_margin - got['min_clearance_m']:.2f} m inside the margin-inflated obstacles")
    if abs(got["duration_ratio"] - 1.0) > 0.10:
        misses.append(f"duration ratio {got['duration_ratio']} outside 1 +- 0.10")
    assert not misses, got

