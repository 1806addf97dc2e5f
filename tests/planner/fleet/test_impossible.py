"""Honest handling of the impossible: unassigned tasks with reasons, no budget exceeded."""

from __future__ import annotations

import pytest

from planner.fleet import budget_violations, solve_routes
from planner.fleet.solve import METHODS
from tests.planner.fleet.instances import random_instance


@pytest.mark.parametrize("method", METHODS)
def test_task_no_uav_can_reach_is_unassigned_with_the_eq12_reason(method: str) -> None:
    inst = random_instance(3, 10, 3)
    data = inst.model_dump()
    for mat in data["cost"]:
        mat[0][4] = None  # no UAV may fly depot -> task 4
    inst = type(inst).model_validate(data)
    result = solve_routes(inst, method, time_limit=0.05)
    assert [u.task for u in result.unassigned] == [4]
    assert "depot->task->depot" in result.unassigned[0].reason
    assert all(4 not in r for r in result.routes)


@pytest.mark.parametrize("method", METHODS)
def test_too_far_task_reason_names_the_cheapest_sortie_and_budget(method: str) -> None:
    inst = random_instance(4, 8, 2)
    data = inst.model_dump()
    for mat in data["cost"]:
        mat[0][2] = mat[2][0] = 10 * max(data["budget"])
    result = solve_routes(type(inst).model_validate(data), method, time_limit=0.05)
    assert [u.task for u in result.unassigned] == [2]
    assert "eq. 12" in result.unassigned[0].reason and "budget" in result.unassigned[0].reason


@pytest.mark.parametrize("method", METHODS)
def test_fleet_budget_too_small_leaves_tasks_unassigned_without_exceeding_any_budget(method: str) -> None:
    inst = random_instance(5, 30, 3, slack=0.15)
    result = solve_routes(inst, method, time_limit=0.05)
    assert budget_violations(inst, result.routes) == []
    assert result.unassigned, "a fleet this short of endurance cannot cover 30 tasks"
    assert all("fleet" in u.reason for u in result.unassigned)
    visited = sorted(i for r in result.routes for i in r[1:-1])
    assert sorted(visited + [int(u.task) for u in result.unassigned]) == list(range(1, 31))


def test_unknown_method_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="method"):
        solve_routes(random_instance(1, 3, 1), "fastest")


def test_full_is_an_alias_of_paper_full() -> None:
    inst = random_instance(1, 12, 2)
    assert solve_routes(inst, "full").routes == solve_routes(inst, "paper-full").routes


def test_bad_seed_and_time_limit_are_clear_errors() -> None:
    inst = random_instance(1, 3, 1)
    with pytest.raises(ValueError, match="seed"):
        solve_routes(inst, seed=-1)
    with pytest.raises(ValueError, match="time_limit"):
        solve_routes(inst, time_limit=0)
