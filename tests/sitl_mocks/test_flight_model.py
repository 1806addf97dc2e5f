"""The mock's flight model against the recorded real flights (tests/data/flights, no SITL needed), and
flown by the navigation parameters it was sent."""

from __future__ import annotations

import numpy as np
import pytest

from bench.mock_calibration import compare, fly_mission, fly_trajectory, recording
from sitl_mocks.flight import Navigation, approach
from sitl_mocks.vehicle import PARAMETERS

# What the model achieves today on the recorded city flights (bench.mock_calibration, docs/mocks.md):
# the duration target (5 %) is met in both modes; the track target (2 m at every instant) is not in
# mission mode, so the bound here guards against a regression, it does not claim the target.
MISSION_TRACK_BOUND = {"ardupilot": 25.0, "px4": 65.0}


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mission_flight_lasts_as_long_as_the_real_one(autopilot: str) -> None:
    """The recorded city mission (same items, same PARAM_SETs) flown by the mock: takeoff-to-touchdown
    within 5 % of the real SITL's, and the track no further from the real one than the model's bound."""
    rec = recording(autopilot)
    got = compare(np.asarray(rec["mission"]["track"])[:, :4], fly_mission(rec, speedup=10.0))
    assert abs(got["ratio"] - 1) <= 0.05, got
    assert got["max_track_m"] <= MISSION_TRACK_BOUND[autopilot], got


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_trajectory_flight_lasts_as_long_as_the_real_one(autopilot: str) -> None:
    """The recorded trajectory streamed by the GCS to the mock at the real flight's 5x: duration within 5 %."""
    rec = recording(autopilot)
    got = compare(np.asarray(rec["trajectory"]["track"])[:, :4], fly_trajectory(rec, speedup=5.0))
    assert abs(got["ratio"] - 1) <= 0.05, got


def defaults(autopilot: str) -> dict[str, float]:
    return {k: v for k, (_, v) in PARAMETERS[autopilot].items()}


def test_navigation_reads_the_parameters_in_each_stacks_units() -> None:
    """ArduCopter's centimetres and PX4's metres give the same limits for the same flight."""
    ap = Navigation.of("ardupilot", {**defaults("ardupilot"), "WPNAV_SPEED": 800.0, "WPNAV_ACCEL": 250.0,
                                     "WPNAV_SPEED_UP": 300.0, "LAND_SPEED": 100.0})
    px = Navigation.of("px4", {**defaults("px4"), "MPC_XY_CRUISE": 8.0, "MPC_ACC_HOR": 2.5,
                               "MPC_Z_V_AUTO_UP": 3.0, "MPC_LAND_SPEED": 1.0})
    for nav in (ap, px):
        assert (nav.speed, nav.accel, nav.speed_up, nav.land_speed) == pytest.approx((8.0, 2.5, 3.0, 1.0))
    assert px.speed == 8.0 and Navigation.of("px4", {**defaults("px4"), "MPC_XY_VEL_MAX": 6.0,
                                                     "MPC_XY_CRUISE": 8.0}).speed == 6.0  # the maximum bounds it


def test_a_climbing_leg_is_bounded_by_the_climb_rate_and_a_short_leg_by_its_length() -> None:
    """AC_WPNav: the horizontal speed, then the vertical limit; SCurve: a short leg cannot reach cruise."""
    nav = Navigation.of("ardupilot", {**defaults("ardupilot"), "WPNAV_SPEED": 800.0, "WPNAV_SPEED_UP": 300.0})
    level, steep = np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.0, 0.8])
    assert nav.leg_speed(level, 20.0) == pytest.approx(8.0)
    assert nav.leg_speed(steep, 20.0) * 0.8 == pytest.approx(3.0)  # 3 m/s up
    assert nav.rest_to_rest(5.0) < nav.rest_to_rest(20.0) < 8.0 < nav.rest_to_rest(200.0)
    assert Navigation.of("px4", defaults("px4")).rest_to_rest(5.0) == float("inf")  # PX4 plans through waypoints


def test_braking_distance_is_kept() -> None:
    """The approach speed lets a jerk-limited vehicle stop in the distance left, not more."""
    assert approach(0.0, 0.0, 2.5, 5.0) == 0.0
    v = approach(20.0, 0.0, 2.5, 5.0)
    t_j = 2.5 / 5.0
    assert v * t_j + v * v / (2 * 2.5) == pytest.approx(20.0)
    assert approach(20.0, 3.0, 2.5, 5.0) > v
