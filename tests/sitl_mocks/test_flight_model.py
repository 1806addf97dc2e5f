"""The mock's flight model against the recorded real flights (tests/data/flights, no SITL needed), and
flown by the navigation parameters it was sent."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bench.mock_calibration import compare, fly_mission, fly_trajectory, recording
from sitl_mocks.flight import Navigation, SCurveChain, SCurveLeg, approach
from sitl_mocks.vehicle import PARAMETERS

# What the model achieves today on the recorded city flights (bench.mock_calibration, docs/mocks.md):
# the duration target (5 %) is met in both modes; the track target (2 m at every instant) is not in
# mission mode (ArduCopter 2.2-2.4 m, PX4 ~41 m), so the bound here guards against a regression, it
# does not claim the target.
MISSION_TRACK_BOUND = {"ardupilot": 3.0, "px4": 50.0}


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


def _city_ardupilot() -> Navigation:
    """The navigation the GCS sets for the recorded city flight (WPNAV_SPEED 8 m/s, ACCEL 2.5, JERK 10)."""
    return Navigation.of("ardupilot", {**defaults("ardupilot"), "WPNAV_SPEED": 800.0, "WPNAV_ACCEL": 250.0,
                                       "WPNAV_ACCEL_Z": 250.0, "WPNAV_SPEED_UP": 300.0, "WPNAV_JERK": 10.0})


def _fly(points: list[np.ndarray], nav: Navigation) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """The chain flown through ``points`` (all pass-through but the last), as AC_WPNav hands it legs:
    positions, speeds every 20 ms and when each waypoint counted as reached."""
    chain, k, t, reached = SCurveChain(), 1, 0.0, []
    chain.set_destination(points[0], points[1], nav, 20.0)
    chain.set_next(points[2], nav, 20.0)
    pos, speed = [], []
    while t < 120.0:
        p, v, _ = chain.step(0.02, nav.radius)
        t += 0.02
        pos.append(p)
        speed.append(float(np.linalg.norm(v)))
        if chain.reached:
            reached.append(t)
            k += 1
            if k == len(points):
                if chain.t >= chain.this.total:  # type: ignore[union-attr]
                    break
                continue
            chain.set_destination(p, points[k], nav, 20.0)
            if k + 1 < len(points):
                chain.set_next(points[k + 1], nav, 20.0)
    return np.array(pos), np.array(speed), reached


def test_an_scurve_leg_is_flown_rest_to_rest_at_the_speed_its_length_allows() -> None:
    """A 19.1 m leg of the city flight: 6.26 m/s at its middle on the real ArduCopter, from rest to rest."""
    nav = _city_ardupilot()
    leg = SCurveLeg(np.zeros(3), np.array([19.1, 0.0, 0.0]), nav, 20.0)
    assert leg.speed == pytest.approx(6.26, abs=0.05)
    assert leg.at(leg.total / 2)[1] == pytest.approx(leg.speed)
    assert leg.at(0.0)[:2] == (0.0, 0.0) and leg.at(leg.total) == (19.1, 0.0, 0.0)
    s = [leg.at(t)[0] for t in np.arange(0.0, leg.total, 0.05)]
    assert all(b >= a for a, b in itertools.pairwise(s))  # never backwards


def test_a_fast_waypoint_overlaps_the_legs_instead_of_stopping() -> None:
    """8 m/s legs through a 4-degree corner keep their speed (no dip at the waypoint) and pass within
    WPNAV_RADIUS of it; into a short leg the speed comes down to what that leg allows, not to a stop."""
    nav = _city_ardupilot()
    bend = [np.zeros(3), np.array([60.0, 0.0, 10.0]), np.array([120.0, 4.0, 10.0]), np.array([180.0, 8.0, 10.0])]
    pos, speed, reached = _fly(bend, nav)
    middle = slice(int(8 / 0.02), int((reached[1] - 2) / 0.02))
    assert speed[middle].min() > 0.97 * 8.0, speed[middle].min()
    assert np.linalg.norm(pos - bend[1], axis=1).min() < nav.radius
    short = [np.zeros(3), np.array([60.0, 0.0, 10.0]), np.array([68.8, 0.0, 10.0]), np.array([128.8, 0.0, 10.0])]
    pos, speed, reached = _fly(short, nav)
    on_short = (pos[:, 0] > 60.0) & (pos[:, 0] < 68.8)
    assert 3.5 < speed[on_short].min() < 4.5  # the real vehicle: 3.9 m/s on the city flight's 8.8 m legs
    assert pos[-1] == pytest.approx(short[-1], abs=1e-6) and speed[-1] < 0.05
