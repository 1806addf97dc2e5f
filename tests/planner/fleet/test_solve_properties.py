"""Properties of every stage-2 method on random asymmetric instances (hypothesis)."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.fleet import METHODS, budget_violations, evaluate_routes, solve_routes
from planner.fleet.objective import route_cost
from planner.model import FleetInstance, Routes
from tests.planner.fleet.instances import random_instance

TINY = 0.03  # seconds of 'default' search: enough to exercise it, short enough for many examples


def _check(instance: FleetInstance, result: Routes) -> None:
    assert len(result.routes) == instance.n_uavs
    visited = [i for r in result.routes for i in r[1:-1]]
    unassigned = [int(u.task) for u in result.unassigned]
    assert all(u.reason for u in result.unassigned)
    # every task exactly once, or listed unassigned
    assert sorted(visited + unassigned) == list(range(1, instance.n_tasks + 1))
    for r in result.routes:
        assert len(r) >= 2 and r[0] == 0 and r[-1] == 0 and 0 not in r[1:-1]
    assert budget_violations(instance, result.routes) == []
    again = evaluate_routes(instance, result.routes)
    for field in ("F", "makespan", "total_cost", "imbalance_cv"):
        assert math.isclose(getattr(result.objective, field), getattr(again, field), rel_tol=1e-12, abs_tol=1e-9)
    costs = [route_cost(instance, u, r) for u, r in enumerate(result.routes)]
    assert math.isclose(again.F, sum(costs) + instance.beta * max(costs), rel_tol=1e-12, abs_tol=1e-9)


instances = st.builds(
    random_instance,
    seed=st.integers(0, 100_000),
    n_tasks=st.integers(0, 18),
    n_uavs=st.integers(1, 5),
    slack=st.sampled_from([0.3, 1.0, 2.0]),
    forbidden=st.sampled_from([0.0, 0.2]),
    positions=st.booleans(),
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(instances, st.sampled_from(METHODS), st.integers(0, 3))
def test_every_method_gives_a_complete_feasible_correctly_scored_solution(
    instance: FleetInstance, method: str, seed: int
) -> None:
    _check(instance, solve_routes(instance, method, seed=seed, time_limit=TINY))


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(instances, st.sampled_from(METHODS), st.integers(0, 3))
def test_deterministic_for_a_seed(instance: FleetInstance, method: str, seed: int) -> None:
    a = solve_routes(instance, method, seed=seed, time_limit=TINY)
    b = solve_routes(instance, method, seed=seed, time_limit=TINY)
    assert a.routes == b.routes and a.unassigned == b.unassigned and a.objective == b.objective


def test_asymmetric_instance_where_direction_matters() -> None:
    instance = random_instance(7, 12, 2, wind=0.5)
    result = solve_routes(instance, "paper-full")
    _check(instance, result)
    longest = max(result.routes, key=len)
    u = result.routes.index(longest)
    assert route_cost(instance, u, longest[::-1]) != pytest.approx(route_cost(instance, u, longest))
    assert route_cost(instance, u, longest[::-1]) >= route_cost(instance, u, longest) - 1e-9


def test_paper_full_never_worse_than_partition_only_and_default_never_worse_than_paper_full() -> None:
    for seed in range(4):
        instance = random_instance(seed, 40, 4)
        po = solve_routes(instance, "partition-only", seed=seed).objective.F
        pf = solve_routes(instance, "paper-full", seed=seed).objective.F
        de = solve_routes(instance, "default", seed=seed, time_limit=0.2).objective.F
        assert pf <= po + 1e-9
        assert de <= pf + 1e-9
