"""Exchange refinement (eq. 20-21): only strict improvements of F, every budget kept."""

from __future__ import annotations

import numpy as np
import pytest

from planner.fleet.embedding import horizontal_positions
from planner.fleet.exchange import exchange_refinement
from planner.fleet.feasibility import feasibility_mask
from planner.fleet.instance import to_arrays
from planner.fleet.routing import build_route
from planner.fleet.solution import Solution
from tests.planner.fleet.instances import random_instance


def test_exchange_strictly_improves_f_and_keeps_budgets() -> None:
    improved = 0
    for seed in range(6):
        inst = random_instance(seed, 30, 3, slack=1.2)
        fa = to_arrays(inst)
        mask = feasibility_mask(fa)
        y = horizontal_positions(inst, fa)
        # a deliberately poor split: tasks dealt round-robin, which leaves much to exchange
        owner = [(i % 3) for i in range(31)]
        routes = [build_route(fa.arc[u], [i for i in range(1, 31) if owner[i] == u and mask[u, i]]) for u in range(3)]
        sol = Solution.from_routes(fa, routes)
        if not sol.feasible(fa):
            continue
        before = sol.objective(fa.beta)
        moves = exchange_refinement(fa, sol, y, mask)
        after = sol.objective(fa.beta)
        assert sol.feasible(fa)
        assert sorted(i for r in sol.routes for i in r[1:-1]) == sorted(i for r in routes for i in r[1:-1])
        assert (moves == 0 and after == before) or after < before
        assert np.allclose(sol.cost, [float(fa.arc[u][np.array(r[:-1]), np.array(r[1:])].sum())
                                      for u, r in enumerate(sol.routes)])
        improved += moves > 0
    assert improved >= 3


def test_from_batch_size_a_screen_takes_several_moves_on_disjoint_routes(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.fleet.exchange as ex

    inst = random_instance(4, ex.BATCH_FROM, 12, slack=1.3)
    fa = to_arrays(inst)
    mask = feasibility_mask(fa)
    y = horizontal_positions(inst, fa)
    owner = [(i % 12) for i in range(fa.n_tasks + 1)]
    routes = [build_route(fa.arc[u], [i for i in fa.tasks if owner[i] == u and mask[u, i]]) for u in range(12)]
    sol = Solution.from_routes(fa, routes)
    assert sol.feasible(fa)
    screens = []
    real = ex._screen

    def counted(*args: object) -> object:
        screens.append(1)
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(ex, "_screen", counted)
    before = sol.objective(fa.beta)
    moves = exchange_refinement(fa, sol, y, mask)
    assert sol.feasible(fa)
    assert sorted(i for r in sol.routes for i in r[1:-1]) == sorted(i for r in routes for i in r[1:-1])
    assert sol.objective(fa.beta) < before
    assert moves > 2 * len(screens)  # one screen per move would make these equal
