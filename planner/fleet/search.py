"""The ``default`` method: ruin-and-recreate on F (eq. 6), past the paper's construction + descent.

Slack-induced string removal (after Christiaens and Vanden Berghe's SISR) around a seed task's
granular neighbourhood, or around the makespan route, removes a few strings of consecutive tasks;
they are re-inserted one by one at the budget-feasible position of least change of F, makespan term
included, with a small blink rate. Touched routes are polished by the directed local search when
the candidate comes close to acceptance.
Candidates are accepted by simulated annealing with a geometric cooling schedule over the iteration
budget; the best solution seen is kept and finished by the exchange refinement of eq. 20-21.

The start is the better of the paper's full method and PyVRP's min-sum solution (``minsum``), so
the search begins from a strong total cost and spends its moves on the makespan trade-off of F.

Determinism: the time limit is converted once, by a fixed formula (``work_budget``), into a number
of iterations; nothing reads the clock afterwards, so a seed gives the same routes on any machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.fleet.exchange import exchange_refinement, nearest_tasks
from planner.fleet.feasibility import sortie_cost
from planner.fleet.instance import FleetArrays
from planner.fleet.routing import cost_of, improve
from planner.fleet.solution import FLEET_BUDGET_REASON, InsertionTable, Solution
from planner.progress import Progress

# Calibration of ``work_budget`` on the reference machine (2 shared cores, CPU seconds), as a cost per
# iteration a + b (N + M): see docs/stage2-fleet.md for the measurement.
RR_COST = (0.44e-3, 0.9e-6)
PYVRP_COST = (0.27e-3, 8.5e-6)
CONSTRUCTION_COST = 0.5
"""Calibration: CPU seconds of the paper-full construction at N + M = 264, scaling with (N + M)^2."""
SEARCH_SHARE = 0.75
"""Share of the time limit, less the construction, for PyVRP and ruin-and-recreate (the rest: finish)."""
PYVRP_SHARE = 0.5
"""Share of the search time given to the PyVRP min-sum core; the rest goes to our F search."""

AVERAGE_REMOVED = 10
MAX_STRING = 10
BLINK = 0.01
MAKESPAN_RUIN = 0.25  # share of ruins seeded on the longest route
T_START = 0.1  # initial temperature as a share of the mean arc cost
T_END = 0.005
POLISH_WINDOW = 0.5  # polish touched routes only when within this many mean arcs of acceptance


def default_time_limit(n_tasks: int) -> float:
    """About 1 s per 60 tasks (1 s, 2 s, 5 s at 60, 120, 240), at least 0.5 s."""
    return max(0.5, n_tasks / 60.0 if n_tasks <= 120 else 2.0 + (n_tasks - 120) / 40.0)


@dataclass(frozen=True)
class WorkBudget:
    """Fixed iteration counts standing for a time limit (so results never depend on the clock)."""

    pyvrp_iterations: int
    search_iterations: int


def work_budget(fa: FleetArrays, time_limit: float) -> WorkBudget:
    """Iterations for a time limit: a fixed, machine-independent formula calibrated once here.

    Per-iteration cost is modelled as affine in N + M for both parts (fixed overhead plus route
    lengths and insertion tables that grow with the instance).
    """
    size = fa.n_tasks + fa.n_uavs
    usable = max(0.0, SEARCH_SHARE * time_limit - CONSTRUCTION_COST * (size / 264.0) ** 2)
    return WorkBudget(
        pyvrp_iterations=int(PYVRP_SHARE * usable / (PYVRP_COST[0] + PYVRP_COST[1] * size)),
        search_iterations=max(1, int((1 - PYVRP_SHARE) * usable / (RR_COST[0] + RR_COST[1] * size))),
    )


def _ruin(sol: Solution, knn: NDArray[np.int64], rng: np.random.Generator, fa: FleetArrays) -> list[int]:
    """Remove a few strings of consecutive tasks from routes near a seed task; return them."""
    owner: dict[int, int] = {x: u for u, r in enumerate(sol.routes) for x in r[1:-1]}
    if not owner:
        return []
    busy = [len(r) - 2 for r in sol.routes if len(r) > 2]
    l_max = min(MAX_STRING, max(1.0, sum(busy) / len(busy)))
    k_max = 4.0 * AVERAGE_REMOVED / (1.0 + l_max) - 1.0
    strings = int(rng.uniform(1.0, k_max + 1.0))
    if rng.random() < MAKESPAN_RUIN:
        longest = sol.routes[int(np.argmax(sol.cost))]
        seed = longest[int(rng.integers(1, len(longest) - 1))] if len(longest) > 2 else None
    else:
        seed = None
    if seed is None:
        tasks = sorted(owner)
        seed = tasks[int(rng.integers(len(tasks)))]
    removed: list[int] = []
    ruined: set[int] = set()
    for c in [seed, *knn[seed].tolist()]:
        if len(ruined) >= strings:
            break
        u = owner.get(int(c))
        if u is None or u in ruined:
            continue
        route = sol.routes[u]
        inner = route[1:-1]
        length = int(rng.integers(1, int(min(len(inner), l_max)) + 1))
        at = inner.index(int(c))
        start = int(rng.integers(max(0, at - length + 1), min(at, len(inner) - length) + 1))
        cut = inner[start : start + length]
        removed.extend(cut)
        sol.routes[u] = [0, *inner[:start], *inner[start + length :], 0]
        sol.cost[u] = cost_of(fa.arc[u], sol.routes[u])
        ruined.add(u)
    return removed


def _recreate(
    fa: FleetArrays,
    sol: Solution,
    tasks: list[int],
    mask: NDArray[np.bool_],
    sortie_rank: NDArray[np.float64],
    rng: np.random.Generator,
) -> set[int]:
    """Re-insert ``tasks`` one by one where F grows least; returns the UAVs whose routes changed."""
    order = rng.random()
    if order < 0.5:
        rng.shuffle(tasks)
    elif order < 0.85:
        tasks.sort(key=lambda x: -sortie_rank[x])
    else:
        tasks.sort(key=lambda x: sortie_rank[x])
    table = InsertionTable(fa, sol, mask)
    touched: set[int] = set()
    for x in tasks:
        best = table.best(x, fa.beta, rng, BLINK)
        if best is None:
            best = table.best(x, fa.beta)
        if best is None:
            sol.unassigned[x] = FLEET_BUDGET_REASON
            continue
        _, u, pos = best
        table.insert(x, u, pos)
        sol.unassigned.pop(x, None)
        touched.add(u)
    return touched


def ruin_and_recreate(
    fa: FleetArrays,
    start: Solution,
    y: NDArray[np.float64],
    mask: NDArray[np.bool_],
    rng: np.random.Generator,
    iterations: int,
    progress: Progress,
) -> Solution:
    """Improve ``start`` for ``iterations`` ruin-and-recreate rounds; returns the best solution found."""
    beta = fa.beta
    knn = nearest_tasks(y, min(fa.n_tasks - 1, 40)) if fa.n_tasks > 1 else np.zeros((fa.n_tasks + 1, 0), np.int64)
    sortie_rank = np.where(mask, sortie_cost(fa), np.inf).min(axis=0)
    current, best = start.copy(), start.copy()
    cur_key, best_key = current.key(beta), best.key(beta)
    n_arcs = max(1, fa.n_tasks + int(np.count_nonzero([len(r) > 2 for r in start.routes])))
    mean_arc = float(start.cost.sum()) / n_arcs if start.cost.sum() > 0 else 1.0
    t0, t1 = T_START * mean_arc, T_END * mean_arc
    report = max(1, iterations // 50)
    for it in range(iterations):
        temperature = t0 * (t1 / t0) ** (it / max(1, iterations - 1))
        cand = current.copy()
        removed = _ruin(cand, knn, rng, fa)
        touched = _recreate(fa, cand, removed + sorted(cand.unassigned), mask, sortie_rank, rng)
        key = cand.key(beta)
        threshold = cur_key[1] - temperature * math.log(max(rng.random(), 1e-300))
        if key[0] <= cur_key[0] and key[1] < threshold + POLISH_WINDOW * mean_arc:
            for u in sorted(touched):
                cand.set_route(fa, u, improve(fa.arc[u], cand.routes[u]))
            key = cand.key(beta)
        if key[0] < cur_key[0] or (key[0] == cur_key[0] and key[1] < threshold):
            current, cur_key = cand, key
            if key < best_key:
                best, best_key = cand.copy(), key
        if it % report == 0:
            progress("stage2-search", it, iterations)
    exchange_refinement(fa, best, y, mask, keep_makespan=False)
    return best
