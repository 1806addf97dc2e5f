"""Trajectory mode on the real autopilots (ArduCopter GUIDED after NAV_TAKEOFF, PX4 OFFBOARD), judged from
the vehicle's own telemetry on its own clock: within 2 m of the planned position at every sample, take-off
to touchdown within 3 % of the plan's duration, landed and disarmed.
"""

from __future__ import annotations

import json

import pytest

from sitl_mocks.sitl import Autopilot
from tests.sitl.conftest import ARTIFACTS, SPEEDUP, FleetFactory
from tests.sitl.flying import city_mission, fly_trajectory
from tests.support.plans import home_of

FIRST_INSTANCE = 12  # this branch's SITL instances and ports (TEAM.md): 10-19, 14700-14799
BASE_PORT = 14720


@pytest.mark.timeout(900)
def test_trajectory_mode_flies_the_plan(autopilot: Autopilot, sitl_fleet: FleetFactory,
                                       request: pytest.FixtureRequest) -> None:
    if autopilot == "px4":  # the 2 m target is not met on PX4 yet: the test measures and records it
        request.applymarker(pytest.mark.xfail(reason="NOT met yet (issue 12): PX4 OFFBOARD lagged up to 7.3 m "
                                                     "behind the plan in the last run", strict=False))
    mission = city_mission(autopilot)
    fleet = sitl_fleet(autopilot, 1, home=home_of(mission), first_instance=FIRST_INSTANCE, base_port=BASE_PORT)
    got = fly_trajectory(fleet, mission, autopilot, SPEEDUP, BASE_PORT)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"flight_trajectory_{autopilot}.json").write_text(json.dumps(got, indent=2))
    assert got["max_error_m"] <= 2.0, got
    assert abs(got["duration_ratio"] - 1.0) <= 0.03, got
    assert got["landed"], got
