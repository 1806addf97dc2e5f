"""The cost of eq. 8 on a real World: each term by hand, feasibility, the penalty, encode / decode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model import UAV, BoxObstacle, Depot, Mission, Origin, Task
from planner.model import Bounds as B
from planner.paths.cost import DESCENT_EFFORT, PathCost
from planner.paths.metaheuristics import optimise
from planner.settings import CostWeights
from planner.world import World
from planner.world.certify import certify

BOUNDS = B(min=(0, 0, 0), max=(200, 200, 100))
MARGIN = 5.0
ONLY = {"length": 0.0, "smoothness": 0.0, "risk": 0.0, "energy": 0.0, "altitude": 0.0}


def world_with_box() -> World:
    """One 20 m cube tower at x, y in [90, 110], up to 60 m."""
    mission = Mission(
        origin=Origin(lat=47.397742, lon=8.545594, alt=488.0),
        bounds=BOUNDS, safety_margin=MARGIN, depot=Depot(position=(10, 100, 0)),
        tasks=[Task(id="t", position=(190, 100, 20))],
        obstacles=[BoxObstacle(min=(90, 90, 0), max=(110, 110, 60))],
        fleet=[UAV(id="u", max_speed=10, max_accel=2, max_climb_rate=2, max_descent_rate=1,
                   max_curvature=0.1, endurance=1000)],
    )
    return World.from_mission(mission)


WORLD = world_with_box()
START, GOAL = np.array([10.0, 100.0, 20.0]), np.array([190.0, 100.0, 20.0])


def cost(weights: dict[str, float] | None = None, n: int = 2, risk: float = 10.0, ceiling: float = 100.0,
         relative: bool = False) -> PathCost:
    """Absolute waypoint coordinates by default, so the cases below read as positions."""
    return PathCost(WORLD, START, GOAL, MARGIN, ceiling, BOUNDS,
                    CostWeights(**(weights or {})), n, risk, relative=relative)


def only(term: str) -> dict[str, float]:
    return {**ONLY, term: 1.0}


# an L-free detour around the tower's south side, 10 m clear of it (5 m beyond the margin)
DETOUR = np.array([90.0, 80.0, 20.0, 110.0, 80.0, 20.0])


def test_box_and_dim() -> None:
    c = cost(n=3, ceiling=80.0)
    assert c.dim == 9
    assert np.array_equal(c.lower, np.tile([0, 0, 0], 3))
    assert np.array_equal(c.upper, np.tile([200, 200, 80], 3))


def test_length_and_smoothness_by_hand() -> None:
    c = cost(only("length"))
    leg = math.hypot(80, 20)
    assert c.evaluate(DETOUR[None])[0] == pytest.approx(2 * leg + 20)
    s = cost(only("smoothness")).evaluate(DETOUR[None])[0]
    assert s == pytest.approx(2 * math.atan2(20, 80) ** 2)  # two turns of atan(20/80), no climb change


def test_risk_by_hand() -> None:
    # the middle segment runs 10 m from the box (5 m beyond the margin): rho = 1 - 5 / 10 = 1/2,
    # 20 m long, so R = 20 / 10 * 0.25 = 0.5 plus the approaches, which stay farther than 15 m except
    # near their ends; with a huge risk distance every piece counts
    r = cost(only("risk")).evaluate(DETOUR[None])[0]
    assert 0.5 <= r < 0.5 + 2 * math.hypot(80, 20) / 10 * 0.25
    far = np.array([60.0, 20.0, 20.0, 140.0, 20.0, 20.0])  # 70 m away: no risk at all
    assert cost(only("risk")).evaluate(far[None])[0] == 0.0


def test_energy_and_altitude_by_hand() -> None:
    hop = np.array([60.0, 150.0, 50.0, 140.0, 150.0, 30.0])  # up 30, down 20, down 10
    e = cost(only("energy")).evaluate(hop[None])[0]
    assert e == pytest.approx(30 + DESCENT_EFFORT * 30)
    h = cost(only("altitude")).evaluate(hop[None])[0]
    assert h == pytest.approx(math.sqrt((30**2 + 10**2) / 2))  # reference altitude is 20 throughout


def test_blocked_straight_line_is_infeasible_and_penalised() -> None:
    c = cost()
    straight = np.array([70.0, 100.0, 20.0, 130.0, 100.0, 20.0])
    assert not c.is_feasible(straight)
    assert c.is_feasible(DETOUR)
    f = c.evaluate(np.vstack([straight, DETOUR]))
    assert f[0] > c.penalty_base > f[1]
    # deeper inside is worse: a path grazing the buffered set beats one through the tower
    graze = np.array([70.0, 87.0, 20.0, 130.0, 87.0, 20.0])  # 3 m from the box: inside the margin
    g = c.evaluate(graze[None])[0]
    assert c.penalty_base < g < f[0]


def test_margin_is_exact_to_the_centimetre() -> None:
    c = cost()
    just_out = np.array([70.0, 100 - 10 - MARGIN - 0.01, 20.0, 130.0, 100 - 10 - MARGIN - 0.01, 20.0])
    just_in = np.array([70.0, 100 - 10 - MARGIN + 0.01, 20.0, 130.0, 100 - 10 - MARGIN + 0.01, 20.0])
    assert c.is_feasible(just_out)
    assert not c.is_feasible(just_in)


def test_ceiling_and_box_violations() -> None:
    c = cost(ceiling=50.0)
    over = np.array([60.0, 150.0, 70.0, 140.0, 150.0, 20.0])
    assert not c.is_feasible(over)
    assert c.evaluate(over[None])[0] > c.penalty_base


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=6, max_size=6))
def test_every_feasible_cost_is_below_the_penalty(u: list[float]) -> None:
    c = cost()
    x = c.lower + np.array(u) * (c.upper - c.lower)
    f = c.evaluate(x[None])[0]
    assert (f < c.penalty_base) == c.is_feasible(x)


def test_relative_encoding_is_the_same_cost_measured_from_the_straight_path() -> None:
    a, r = cost(n=2), cost(n=2, relative=True)
    straight = np.array([70.0, 100.0, 20.0, 130.0, 100.0, 20.0])
    assert np.allclose(r.reference, straight)
    assert np.allclose(r.lower, a.lower - straight) and np.allclose(r.upper, a.upper - straight)
    pts = np.vstack([DETOUR, straight, [5.0, 5.0, 5.0, 150.0, 20.0, 90.0]])
    assert np.allclose(r.evaluate(pts - straight), a.evaluate(pts))
    assert np.allclose(r.decode(np.zeros(6)), [START, [70, 100, 20], [130, 100, 20], GOAL])
    assert np.allclose(r.encode(a.decode(DETOUR)), DETOUR - straight)


def test_decode_and_encode() -> None:
    c = cost(n=4)
    x = np.arange(12, dtype=float)
    line = c.decode(x)
    assert line.shape == (6, 3)
    assert np.array_equal(line[0], START) and np.array_equal(line[-1], GOAL)
    assert np.array_equal(c.encode(line), x)
    # fewer vertices than waypoints: the geometry is kept, spare points lie on the longest segment
    corner = np.array([START, [100.0, 60.0, 20.0], GOAL])
    enc = c.decode(c.encode(corner))
    assert enc.shape == (6, 3)
    assert any(np.allclose(p, [100, 60, 20]) for p in enc)
    assert np.linalg.norm(np.diff(enc, axis=0), axis=1).sum() == pytest.approx(
        np.linalg.norm(np.diff(corner, axis=0), axis=1).sum())
    # more vertices than waypoints: the nearly collinear ones go first
    wiggly = np.array([START, [50, 100.1, 20], [100, 60, 20], [120, 60, 20], [150, 100.2, 20],
                       [160, 100, 20], [170, 100.1, 20], GOAL])
    kept = c.decode(c.encode(wiggly))
    assert any(np.allclose(p, [100, 60, 20]) for p in kept)
    assert any(np.allclose(p, [120, 60, 20]) for p in kept)


def test_optimiser_finds_a_feasible_detour_from_random_init() -> None:
    c = cost(n=3)
    res = optimise("de_ewoa", c, 30, 30, np.random.default_rng(4))
    assert c.is_feasible(res.best_x)
    assert res.best_cost < c.penalty_base
    assert certify(WORLD, c.decode(res.best_x), MARGIN, 100.0).ok


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="n_waypoints"):
        cost(n=0)
    with pytest.raises(ValueError, match="ceiling"):
        cost(ceiling=-1.0)
    with pytest.raises(ValueError, match="coordinates"):
        cost().evaluate(np.zeros((2, 5)))
