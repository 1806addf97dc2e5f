"""Trajectory mode on the real autopilots (ArduCopter GUIDED after NAV_TAKEOFF, PX4 OFFBOARD), judged from
the vehicle's own telemetry on its own clock: within 2 m of the planned position at every sample, take-off
to touchdown within 3 % of the plan's duration, landed and disarmed.
"""

from __future__ import annotations

import json

import pytest

from sitl_mocks.sitl import Autopilot
from sitl_mocks.tracking import home_of
from tests.sitl.conftest import ARTIFACTS, SPEEDUP, FleetFactory
from tests.sitl.flying import city_mission, fly_trajectory

FIRST_INSTANCE = 12  # this branch's SITL instances and ports (TEAM.md): 10-19, 14700-14799
BASE_PORT = 14720


@pytest.mark.timeout(900)
def test_trajectory_mode_flies_the_plan(autopilot: Autopilot, sitl_fleet: FleetFactory) -> None:
    mission = city_mission(autopilot)
    fleet = sitl_fleet(autopilot, 1, home=home_of(mission), first_instance=FIRST_INSTANCE, base_port=BASE_PORT)
    got = fly_trajectory(fleet, mission, autopilot, SPEEDUP, BASE_PORT)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"flight_trajectory_{autopilot}.json").write_text(json.dumps(got, indent=2))
    assert got["max_error_m"] <= 2.0, got
    assert abs(got["duration_ratio"] - 1.0) <= 0.03, got
    assert got["landed"], got
