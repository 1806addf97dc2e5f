"""The motion model of eq. 9 against hand-computed profiles."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model import UAV
from planner.paths.motion import PathGeometry, travel_time, travel_times

UAV_A = UAV(id="a", max_speed=10, max_accel=2, max_climb_rate=2, max_descent_rate=1,
            max_curvature=0.1, endurance=1000)


def P(*pts: tuple[float, float, float]) -> np.ndarray:
    return np.array(pts, dtype=float)


def test_straight_cruise_is_trapezoid() -> None:
    # 0 -> 10 m/s at 2 m/s^2 takes 5 s over 25 m, same to stop: 10 + 950 / 10
    assert travel_time(P((0, 0, 0), (1000, 0, 0)), UAV_A) == pytest.approx(105.0)


def test_short_segment_is_triangle() -> None:
    # never reaches cruise: t = 2 sqrt(l / a)
    assert travel_time(P((0, 0, 0), (16, 0, 0)), UAV_A) == pytest.approx(2 * math.sqrt(8))


def test_climb_and_descent_rates_make_it_directed() -> None:
    up = travel_time(P((0, 0, 0), (0, 0, 100)), UAV_A)
    down = travel_time(P((0, 0, 100), (0, 0, 0)), UAV_A)
    assert up == pytest.approx(1 + 1 + 98 / 2)  # 2 m/s: 1 s and 1 m each ramp
    assert down == pytest.approx(0.5 + 0.5 + 99.5 / 1)  # 1 m/s: 0.5 s and 0.25 m each ramp


def test_diagonal_climb_limited_by_rate() -> None:
    # 45 deg: vertical speed 2 m/s means along-path 2 sqrt(2); the horizontal limit (14.1) does not bind
    v = 2 * math.sqrt(2)
    length = 100 * math.sqrt(2)
    expected = 2 * v / 2 + (length - v * v / 2) / v
    assert travel_time(P((0, 0, 0), (100, 0, 100)), UAV_A) == pytest.approx(expected)


def test_right_angle_corner_at_curvature_limit() -> None:
    # R = 1 / 0.1 = 10 m (the 1 m deviation radius 2.41 m is tighter than allowed), v_c = sqrt(2 * 10);
    # the arc's 10 * pi / 2 m are flown at v_c, centred on the vertex
    vc = math.sqrt(20)
    arc = 10 * math.pi / 2
    straight = 100 - arc / 2
    # straight piece: accelerate to 10 (25 m, 5 s), cruise, brake to vc ((100 - 20) / 4 = 20 m)
    t_straight = 5 + (10 - vc) / 2 + (straight - 25 - 20) / 10
    assert travel_time(P((0, 0, 0), (100, 0, 0), (100, 100, 0)), UAV_A) == pytest.approx(
        2 * t_straight + arc / vc
    )


def test_gentle_corner_costs_almost_nothing() -> None:
    straight = travel_time(P((0, 0, 0), (1000, 0, 0)), UAV_A)
    bent = travel_time(P((0, 0, 0), (500, 0, 0), (1000, 1, 0)), UAV_A)
    assert straight <= bent < straight + 1e-3


def test_sharper_turn_is_slower() -> None:
    times = [travel_time(P((0, 0, 0), (200, 0, 0), (200 + 200 * math.cos(a), 200 * math.sin(a), 0)), UAV_A)
             for a in np.radians([10, 45, 90, 135, 170])]
    assert all(b > a for a, b in itertools.pairwise(times))


def test_duplicate_points_and_single_point() -> None:
    assert travel_time(P((0, 0, 0), (0, 0, 0), (500, 0, 0), (500, 0, 0), (1000, 0, 0)), UAV_A) == (
        pytest.approx(105.0)
    )
    assert travel_time(P((3, 4, 5)), UAV_A) == 0.0


def test_travel_times_matrix_matches_single_calls() -> None:
    rng = np.random.default_rng(3)
    polys = [rng.random((int(rng.integers(2, 8)), 3)) * [500, 500, 100] for _ in range(40)]
    fast = UAV_A.model_copy(update={"id": "b", "max_speed": 15.0, "max_accel": 4.0})
    uavs = [UAV_A, fast, UAV_A]
    T = travel_times(polys, uavs)
    assert T.shape == (3, 40)
    for j, p in enumerate(polys):
        assert T[0, j] == pytest.approx(travel_time(p, UAV_A))
        assert T[1, j] == pytest.approx(travel_time(p, fast))
    assert np.array_equal(T[0], T[2])
    assert np.all(T[1] < T[0])
    assert np.array_equal(travel_times(PathGeometry.of(polys), uavs), T)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-300, 300)] * 3), min_size=2, max_size=8))
def test_time_bounded_by_physics(pts: list[tuple[float, float, float]]) -> None:
    """Never faster than flying the whole length at the top along-path speed; finite; >= 0."""
    poly = np.array(pts)
    t = travel_time(poly, UAV_A)
    length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
    top = math.hypot(UAV_A.max_speed, UAV_A.max_climb_rate)
    assert math.isfinite(t) and t >= 0
    assert t >= length / top - 1e-6


def test_bad_deviation_is_an_error() -> None:
    with pytest.raises(ValueError, match="corner_deviation"):
        travel_time(P((0, 0, 0), (1, 0, 0)), UAV_A, corner_deviation=0)
