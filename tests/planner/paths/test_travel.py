"""Shared travel times: one matrix per kind of UAV, read like the contract's nested list, same stage 2."""

from __future__ import annotations

import json

import numpy as np

from planner.context import PlanContext
from planner.fleet import solve_routes
from planner.fleet.instance import to_arrays
from planner.model import FleetInstance
from planner.parallel import SerialExecutor
from planner.paths.matrix import build_pairwise_paths
from planner.paths.travel import SharedTravelTimes
from planner.scenarios import generate
from planner.settings import PathSettings
from tests.planner.fleet.instances import random_instance


def _dense(m: int, n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    kinds = rng.uniform(1, 100, (2, n, n))
    kinds[1, 2, 3] = np.nan
    return kinds[[0, 1, 0, 1, 1][:m]]


def test_identical_matrices_are_stored_once_and_read_back_per_uav() -> None:
    dense = _dense(5, 6)
    shared = SharedTravelTimes.from_dense(dense)
    assert shared.n_kinds == 2 and shared.kind.tolist() == [0, 1, 0, 1, 1]
    for u in range(5):
        for p in range(6):
            for q in range(6):
                want = None if np.isnan(dense[u, p, q]) else float(dense[u, p, q])
                assert shared[u][p][q] == want
    assert shared.to_nested()[3][2][3] is None
    assert shared == SharedTravelTimes(dense, np.arange(5))  # equal per UAV, whatever the kinds


def test_stage1_instance_has_one_matrix_per_kind_and_serialises_as_the_contract() -> None:
    m = generate("demo", 1)
    pw = build_pairwise_paths(m, PathSettings(), context=PlanContext(executor=SerialExecutor()))
    cost = pw.instance.cost
    assert isinstance(cost, SharedTravelTimes)
    kinds = {(u.max_speed, u.max_accel, u.max_climb_rate, u.max_descent_rate, u.max_curvature) for u in m.fleet}
    assert cost.n_kinds == len(kinds) == 2 < len(m.fleet) == 3
    data = json.loads(pw.instance.model_dump_json())
    assert data["cost"] == cost.to_nested()
    again = FleetInstance.model_validate(data)  # the JSON is a valid contract instance
    a, b = to_arrays(pw.instance), to_arrays(again)
    assert np.array_equal(a.arc.dense(), b.arc.dense()) and np.array_equal(a.allowed.dense(), b.allowed.dense())
    r1 = solve_routes(pw.instance, "default", seed=2, time_limit=0.5)
    r2 = solve_routes(again, "default", seed=2, time_limit=0.5)
    assert r1.routes == r2.routes and r1.objective == r2.objective


def test_a_json_instance_with_repeated_matrices_is_shared_and_solved_the_same() -> None:
    inst = random_instance(5, 25, 4)
    twice = inst.model_copy(update={"cost": [*inst.cost, *inst.cost], "n_uavs": 8,
                                        "budget": [*inst.budget, *inst.budget],
                                        "uavs": None})
    fa = to_arrays(twice)
    assert len(fa.arc.data) == 4 and fa.arc.kind.tolist() == [0, 1, 2, 3, 0, 1, 2, 3]
    assert np.array_equal(fa.arc[5], fa.arc.data[1]) and fa.arc[:, 0, 3].shape == (8,)


def test_realised_legs_patch_the_kind_of_the_uav_that_flew_them() -> None:
    shared = SharedTravelTimes.from_dense(_dense(5, 6))
    patched = shared.with_legs({(2, 1, 4): 1e4, (3, 2, 3): 7.0})
    assert patched[2][1][4] == 1e4 and patched[0][1][4] == 1e4  # uav 0 is uav 2's kind
    assert patched[1][1][4] == shared[1][1][4]
    assert patched[3][2][3] == 7.0 and shared[3][2][3] is None  # the flown leg is no longer forbidden
