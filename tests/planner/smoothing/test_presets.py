"""The issue's acceptance checks on the three paper presets (slow: stages 1 and 2 run first).

Every smoothed leg certified at the margin (checked again here, independently of the stage, on
dense points of the flown curve); every trajectory sample, at 0.05 s, within the UAV's speed,
acceleration and climb / descent limits by finite differences of the samples; separation kept.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.fleet import solve_routes
from planner.pipeline import uav_plans
from planner.scenarios import generate
from planner.smoothing import smooth_routes
from planner.world.world import World

DT = 0.05


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["paper-60-6", "paper-120-12", "paper-240-24"])
def test_preset_legs_certified_and_samples_within_limits(preset: str) -> None:
    from planner.paths.matrix import build_pairwise_paths

    mission = generate(preset, 1)
    pairwise = build_pairwise_paths(mission, mission.planner.paths)
    routes = solve_routes(pairwise.instance, "default", mission.planner.fleet, seed=1)
    world = World.from_mission(mission)
    settings = mission.planner.smoothing.model_copy(update={"sample_dt": DT})
    result = smooth_routes(mission, world, pairwise, routes, settings)
    n_legs = 0
    for u, (legs, plan) in enumerate(zip(result.legs, uav_plans(mission, pairwise.problem, result, DT), strict=True)):
        uav = mission.fleet[u]
        for leg in legs:
            n_legs += 1
            pts = leg.curve.at_s(np.linspace(0.0, leg.curve.length, max(2000, int(leg.curve.length * 20))))
            assert world.clearance(pts).min() >= mission.safety_margin, f"{uav.id} leg not certified"
            assert pts[:, 2].max() <= mission.ceiling_of(uav) + 1e-9
        if plan.trajectory is None:
            continue
        t = np.asarray(plan.trajectory.t)
        p = np.asarray(plan.trajectory.position)
        dt = np.diff(t)
        assert dt.max() <= DT + 1e-9
        v = np.diff(p, axis=0) / dt[:, None]
        assert np.linalg.norm(v, axis=1).max() <= uav.max_speed * (1 + 1e-6)
        assert v[:, 2].max() <= uav.max_climb_rate * (1 + 1e-6)
        assert -v[:, 2].min() <= uav.max_descent_rate * (1 + 1e-6)
        uniform = np.flatnonzero(np.abs(dt - DT) < 1e-9)
        pairs = uniform[np.isin(uniform + 1, uniform)]
        acc = (v[pairs + 1] - v[pairs]) / DT
        assert np.linalg.norm(acc, axis=1).max() <= uav.max_accel * (1 + 1e-3)
    assert n_legs > 0
    assert result.min_separation >= settings.min_separation
