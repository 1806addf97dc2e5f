"""Eq. 12-19: feasibility mask, surrogate weights and loads, MDS positions, weighted partition."""

from __future__ import annotations

import numpy as np
import pytest

from planner.fleet.embedding import classical_mds, horizontal_positions
from planner.fleet.feasibility import feasibility_mask, imbalance, load_cv, loads, surrogate_weights
from planner.fleet.instance import FORBIDDEN, InstanceError, to_arrays
from planner.fleet.partition import weighted_partition
from planner.model import FleetInstance
from tests.planner.fleet.instances import random_instance


def _two_uav_instance() -> FleetInstance:
    # depot, tasks 1 and 2; UAV 0 is slow to task 2, UAV 1 may not fly 2 -> 0.
    c0 = [[0, 10, 40], [12, 0, 5], [45, 6, 0]]
    c1 = [[0, 20, 15], [22, 0, 7], [None, 8, 0]]
    return FleetInstance(n_tasks=2, n_uavs=2, beta=0.5, service_time=[0, 3, 4], budget=[60, 100], cost=[c0, c1])


def test_mask_weights_and_loads_follow_eq_12_to_15() -> None:
    fa = to_arrays(_two_uav_instance())
    mask = feasibility_mask(fa)
    # eq. 12: UAV 0 task 1: 10 + 3 + 12 = 25 <= 60; task 2: 40 + 4 + 45 = 89 > 60. UAV 1 task 2: 2 -> 0 forbidden.
    assert mask.tolist() == [[False, True, False], [False, True, False]]
    w = surrogate_weights(fa, 0.5)
    assert w[0, 1] == pytest.approx(3 + 0.5 * (10 + 12))  # eq. 13
    assert w[1, 1] == pytest.approx(3 + 0.5 * (20 + 22))
    assert w[1, 2] == pytest.approx(4 + 0.5 * (15 + FORBIDDEN))
    owner = np.array([-1, 0, 1])
    load = loads(w, owner)
    assert load.tolist() == pytest.approx([w[0, 1], w[1, 2]])  # L_u
    assert imbalance(np.array([1.0, 3.0])) == pytest.approx(2.0)  # eq. 15: (1-2)^2 + (3-2)^2
    assert load_cv(np.array([2.0, 2.0])) == 0.0


def test_invalid_numbers_are_named() -> None:
    data = _two_uav_instance().model_dump()
    data["cost"][1][0][2] = -1.0
    with pytest.raises(InstanceError, match=r"cost\[1\]\[0\]\[2\]"):
        to_arrays(FleetInstance.model_validate(data))
    data = _two_uav_instance().model_dump()
    data["service_time"][0] = 5.0
    with pytest.raises(InstanceError, match=r"service_time\[0\]"):
        to_arrays(FleetInstance.model_validate(data))


def test_classical_mds_recovers_a_planar_layout() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 100, (12, 2))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    y = classical_mds(d)
    assert np.allclose(np.linalg.norm(y[:, None] - y[None], axis=2), d, atol=1e-6)


def test_positions_come_from_the_instance_when_given_else_from_mds() -> None:
    with_pos = random_instance(2, 10, 2)
    fa = to_arrays(with_pos)
    assert np.array_equal(horizontal_positions(with_pos, fa), np.asarray(with_pos.positions)[:, :2])
    without = random_instance(2, 10, 2, positions=False)
    y = horizontal_positions(without, to_arrays(without))
    assert y.shape == (11, 2) and np.all(np.isfinite(y))


def test_partition_assigns_every_servable_task_to_a_feasible_uav_and_balances() -> None:
    inst = random_instance(11, 80, 5, slack=3.0)
    fa = to_arrays(inst)
    mask = feasibility_mask(fa)
    w = surrogate_weights(fa, 0.5)
    y = horizontal_positions(inst, fa)
    common = dict(gamma=0.1, tolerance=0.0, rng=np.random.default_rng(1))
    one = weighted_partition(fa, y, w, mask, eta0=0.5, max_iterations=1, **common)  # type: ignore[arg-type]
    many = weighted_partition(fa, y, w, mask, eta0=0.5, max_iterations=200, **common)  # type: ignore[arg-type]
    for part in (one, many):
        for i in range(1, 81):
            assert part.owner[i] >= 0 and mask[part.owner[i], i]
    # the offsets of eq. 18 bring the surrogate loads closer together than plain nearest-anchor
    assert load_cv(many.load) < load_cv(one.load)
    assert abs(float(many.offsets.sum())) < 1e-6 * max(1.0, float(np.abs(many.offsets).max()))  # re-centred
