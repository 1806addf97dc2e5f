"""The whole stage on the hand-made scene: certified legs, limits checked by differentiating the
samples, exact task visits and holds, endurance re-check, separation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.model import Mission, Routes, UavPlan
from planner.paths.types import PairwisePaths
from planner.pipeline import uav_plans
from planner.settings import SmoothingSettings
from planner.smoothing import SmoothingResult, smooth_routes
from planner.smoothing.curve import Curve
from planner.world.certify import certify
from planner.world.world import World

DT = 0.05


@pytest.fixture(scope="module")
def result(mission: Mission, world: World, pairwise: PairwisePaths, routes: Routes) -> SmoothingResult:
    return smooth_routes(mission, world, pairwise, routes, SmoothingSettings(sample_dt=DT))


@pytest.fixture(scope="module")
def plans(mission: Mission, pairwise: PairwisePaths, result: SmoothingResult) -> list[UavPlan]:
    """The contract's UAV plans, as the pipeline builds them from stage 3's result."""
    return uav_plans(mission, pairwise.problem, result, DT)


def _arrays(plan: UavPlan) -> tuple[np.ndarray, np.ndarray]:
    assert plan.trajectory is not None
    return np.asarray(plan.trajectory.t), np.asarray(plan.trajectory.position)


def test_limits_hold_on_finite_differences_of_the_samples(mission: Mission, plans: list[UavPlan]) -> None:
    for uav, plan in zip(mission.fleet, plans, strict=True):
        if not plan.legs:
            continue
        t, p = _arrays(plan)
        # resample on an exact 0.05 s grid from the contract's own samples is not needed: the grid is
        # uniform except at event times, so differentiate with the actual time steps
        dt = np.diff(t)
        assert dt.max() <= DT + 1e-9
        v = np.diff(p, axis=0) / dt[:, None]
        speed = np.linalg.norm(v, axis=1)
        assert speed.max() <= uav.max_speed * (1 + 1e-6)
        assert v[:, 2].max() <= uav.max_climb_rate * (1 + 1e-6)
        assert -v[:, 2].min() <= uav.max_descent_rate * (1 + 1e-6)
        uniform = np.flatnonzero(np.abs(dt - DT) < 1e-9)
        pairs = uniform[np.isin(uniform + 1, uniform)]
        acc = (v[pairs + 1] - v[pairs]) / DT
        assert np.linalg.norm(acc, axis=1).max() <= uav.max_accel * (1 + 1e-3)


def test_routes_go_depot_to_depot_through_every_task(mission: Mission, routes: Routes,
                                                       plans: list[UavPlan]) -> None:
    depot = np.asarray(mission.depot.position)
    for route, plan in zip(routes.routes, plans, strict=True):
        if not plan.legs:
            assert plan.trajectory is None and plan.tasks == []
            continue
        t, p = _arrays(plan)
        assert np.allclose(p[0], depot) and np.allclose(p[-1], depot)
        assert t[0] == pytest.approx(plan.departure_delay)
        assert t[-1] - t[0] == pytest.approx(plan.realised_duration)
        for node in route[1:-1]:
            task = mission.tasks[node - 1]
            at = np.flatnonzero(np.linalg.norm(p - np.asarray(task.position), axis=1) < 1e-6)
            assert len(at), f"{task.id} never visited exactly"
            assert t[at].max() - t[at].min() >= task.service_time - 1e-6


def test_legs_and_their_holds_add_up_to_the_flown_duration(mission: Mission, plans: list[UavPlan]) -> None:
    service = {t.id: t.service_time for t in mission.tasks}
    for plan in plans:
        if not plan.legs:
            continue
        assert [leg.hold >= service.get(leg.to, 0.0) for leg in plan.legs] == [True] * len(plan.legs)
        assert plan.legs[-1].hold == 0.0
        assert sum(leg.duration + leg.hold for leg in plan.legs) == pytest.approx(plan.realised_duration)


def test_every_leg_is_certified(mission: Mission, world: World, result: SmoothingResult) -> None:
    for legs in result.legs:
        for leg in legs:
            pts = leg.curve.at_s(np.linspace(0.0, leg.curve.length, 5000))
            assert world.clearance(pts).min() >= mission.safety_margin
            pts_cert, _, bound = leg.curve.certification_polyline()
            assert certify(world, pts_cert, mission.safety_margin + bound).ok


def test_spline_in_the_plan_is_the_flown_curve(result: SmoothingResult, plans: list[UavPlan]) -> None:
    from scipy.interpolate import BSpline

    for plan, legs in zip(plans, result.legs, strict=True):
        for model, leg in zip(plan.legs, legs, strict=True):
            if model.spline is None:
                continue
            spl = BSpline(np.asarray(model.spline.knots), np.asarray(model.spline.control_points), 3)
            xi = np.linspace(0, 1, 50)
            assert np.allclose(spl(xi), leg.curve.points(xi))


def test_separation_between_airborne_uavs(result: SmoothingResult, plans: list[UavPlan]) -> None:
    flying = [p for p in plans if p.trajectory is not None]
    assert len(flying) >= 2
    grid = np.arange(0.0, max(p.departure_delay + p.realised_duration for p in flying), DT)
    tracks = []
    for plan in flying:
        t, p = _arrays(plan)
        inside = (grid >= t[0]) & (grid <= t[-1])
        pos = np.full((len(grid), 3), np.nan)
        pos[inside] = np.column_stack([np.interp(grid[inside], t, p[:, c]) for c in range(3)])
        tracks.append(pos)
    d = np.linalg.norm(tracks[0] - tracks[1], axis=1)
    assert np.nanmin(d) >= SmoothingSettings().min_separation
    assert result.min_separation >= SmoothingSettings().min_separation


def test_realised_leg_times_and_endurance(mission: Mission, world: World, pairwise: PairwisePaths,
                                          routes: Routes, result: SmoothingResult) -> None:
    for u, route in enumerate(routes.routes):
        for p, q in itertools.pairwise(route):
            if p != q:
                assert result.realised_leg_times[(u, p, q)] > 0
    tight = mission.model_copy(deep=True)
    tight.fleet[0].endurance = 30.0
    short = smooth_routes(tight, world, pairwise, routes, SmoothingSettings())
    assert short.over_budget == [0]
    assert [p.over_budget for p in uav_plans(tight, pairwise.problem, short, DT)][:2] == [True, False]
    assert any("endurance" in w for w in short.warnings)
    flown = short.uavs[0].timed
    assert flown is not None and short.overrun == pytest.approx(flown.duration / 30.0 - 1.0)
    assert result.overrun == 0.0  # nobody over budget: stage 2's budgets stay as they are


def test_bad_routes_are_clear_errors(mission: Mission, world: World, pairwise: PairwisePaths,
                                     routes: Routes) -> None:
    bad = routes.model_copy(update={"routes": [[1, 2, 0], [0, 0], [0, 0]]})
    with pytest.raises(ValueError, match=r"routes\[0\]"):
        smooth_routes(mission, world, pairwise, bad, SmoothingSettings())
    missing = PairwisePaths(pairwise.problem, pairwise.geometry_class, {})
    with pytest.raises(ValueError, match="no raw path"):
        smooth_routes(mission, world, missing, routes, SmoothingSettings())


def test_curve_from_polyline_has_stops_at_corners() -> None:
    c = Curve.from_polyline(np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0], [20, 10, 0]]))
    assert len(c.corners) == 1 and c.length == pytest.approx(30.0)


@pytest.mark.parametrize("method", ["raw", "uniform", "fixed-knot"])
def test_baseline_routes_are_within_limits_too(mission: Mission, world: World, pairwise: PairwisePaths,
                                               routes: Routes, method: str) -> None:
    from planner.smoothing.stage import smooth_uav

    uav = mission.fleet[1]
    legs, timed, _ = smooth_uav(mission, world, pairwise, 1, routes.routes[1], SmoothingSettings(method=method))
    assert timed is not None
    t = np.arange(0.0, timed.duration, DT)
    p = timed.state(t)[0]
    v = np.diff(p, axis=0) / DT
    a = np.diff(p, 2, axis=0) / DT**2
    assert np.linalg.norm(v, axis=1).max() <= uav.max_speed * (1 + 1e-6)
    assert np.linalg.norm(a, axis=1).max() <= uav.max_accel * (1 + 1e-3)
    assert v[:, 2].max() <= uav.max_climb_rate * (1 + 1e-6)
    if method == "raw":
        assert all(leg.curve.degree == 1 for leg in legs)
