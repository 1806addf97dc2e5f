"""Stage 2 entry point: ``solve_routes(instance, method, ...) -> Routes``.

Methods (the paper's Table 1 plus ours):

* ``cost-greedy``, ``greedy-balance``: the baseline assignments of ``baselines``;
* ``partition-only``: the weighted spatial partition of eq. 16-19;
* ``paper-full`` (alias ``full``): partition, then exchange refinement of eq. 20-21;
* ``default``: the better of paper-full and PyVRP's min-sum routes, then ruin-and-recreate on F,
  within a deterministic work budget.

Every method routes each UAV's tasks by cheapest insertion and the directed local search on its exact
matrix, repairs budgets (eq. 5), and lists every task it could not place with the reason.
"""

from __future__ import annotations

import time

import numpy as np

from planner.fleet.baselines import cost_greedy_owner, greedy_balance_owner
from planner.fleet.embedding import horizontal_positions
from planner.fleet.exchange import exchange_refinement
from planner.fleet.feasibility import feasibility_mask, sortie_cost, surrogate_weights
from planner.fleet.instance import FORBIDDEN, FleetArrays, to_arrays
from planner.fleet.minsum import minsum_pyvrp
from planner.fleet.objective import budget_violations, evaluate_routes
from planner.fleet.partition import weighted_partition
from planner.fleet.routing import build_route
from planner.fleet.search import default_time_limit, ruin_and_recreate, work_budget
from planner.fleet.solution import Solution, repair_budgets
from planner.model import FleetInstance, Routes, Unassigned
from planner.progress import Progress, no_progress
from planner.settings import FleetSettings

METHODS = ("cost-greedy", "greedy-balance", "partition-only", "paper-full", "default")
ALIASES = {"full": "paper-full", "greedy_balance": "greedy-balance", "cost_greedy": "cost-greedy"}


def canonical_method(method: str) -> str:
    """The method's canonical name; raises ``ValueError`` naming the choices for an unknown one."""
    name = ALIASES.get(method, method)
    if name not in METHODS:
        raise ValueError(f"method: unknown method {method!r} (choose from {', '.join(METHODS)}, full)")
    return name


def _impossible_reason(fa: FleetArrays, sortie: np.ndarray, i: int, names: list[str]) -> str:
    u = int(np.argmin(sortie[:, i]))
    if sortie[u, i] >= FORBIDDEN:
        return "no UAV can serve it within its budget: no UAV has an allowed depot->task->depot sortie"
    return (
        f"no UAV can serve it within its budget (eq. 12): its cheapest isolated sortie takes "
        f"{sortie[u, i]:.1f} s on {names[u]}, whose budget is {fa.budget[u]:.1f} s"
    )


def solve_routes(
    instance: FleetInstance,
    method: str = "default",
    settings: FleetSettings | None = None,
    seed: int = 1,
    time_limit: float | None = None,
    progress: Progress = no_progress,
) -> Routes:
    """Assign and route every task of a fleet instance; one depot-to-depot route per UAV.

    Deterministic for (instance, method, settings, seed, time_limit): the time limit is turned into
    a fixed work budget once (``search.work_budget``), the clock never steers a decision.
    """
    started = time.perf_counter()
    method = canonical_method(method)
    if seed < 0:
        raise ValueError(f"seed: must be >= 0 (got {seed})")
    if time_limit is not None and not time_limit > 0:
        raise ValueError(f"time_limit: must be a positive number of seconds (got {time_limit})")
    settings = settings or FleetSettings()
    fa = to_arrays(instance)
    rng = np.random.default_rng(seed)
    mask = feasibility_mask(fa)
    weights = surrogate_weights(fa, settings.lambda_)
    names = instance.uavs or [f"uav[{u}]" for u in range(fa.n_uavs)]
    progress("stage2", 0, 4)

    y = horizontal_positions(instance, fa) if method not in ("cost-greedy", "greedy-balance") else None
    if method == "cost-greedy":
        owner = cost_greedy_owner(weights, mask)
    elif method == "greedy-balance":
        owner = greedy_balance_owner(weights, mask)
    else:
        assert y is not None
        owner = weighted_partition(
            fa,
            y,
            weights,
            mask,
            eta0=settings.eta0,
            gamma=settings.gamma,
            max_iterations=settings.partition_iterations,
            tolerance=settings.imbalance_tolerance,
            rng=rng,
        ).owner
    progress("stage2", 1, 4)

    routes = [build_route(fa.arc[u], np.nonzero(owner == u)[0].tolist()) for u in range(fa.n_uavs)]
    sol = Solution.from_routes(fa, routes)
    repair_budgets(fa, sol, fa.beta, mask)
    progress("stage2", 2, 4)

    if method in ("paper-full", "default"):
        assert y is not None
        exchange_refinement(fa, sol, y, mask)
    progress("stage2", 3, 4)

    if method == "default":
        limit = time_limit if time_limit is not None else settings.time_limit
        limit = limit if limit is not None else default_time_limit(fa.n_tasks)
        budget = work_budget(fa, limit)
        if budget.pyvrp_iterations > 0 and fa.n_tasks > 1:
            core = minsum_pyvrp(fa, mask, budget.pyvrp_iterations, seed, optional=bool(sol.unassigned))
            repair_budgets(fa, core, fa.beta, mask)
            if core.key(fa.beta) < sol.key(fa.beta):
                sol = core
        assert y is not None
        sol = ruin_and_recreate(fa, sol, y, mask, rng, budget.search_iterations, progress)
    progress("stage2", 4, 4)

    sortie = sortie_cost(fa)
    unassigned = [Unassigned(task=i, reason=sol.unassigned[i]) for i in sorted(sol.unassigned)]
    for i in fa.tasks:
        if not mask[:, i].any():
            unassigned.append(Unassigned(task=i, reason=_impossible_reason(fa, sortie, i, names)))
    unassigned.sort(key=lambda x: int(x.task))
    objective = evaluate_routes(instance, sol.routes)
    problems = budget_violations(instance, sol.routes)
    if problems:  # a defect of this module, never an input error
        raise AssertionError("stage 2 produced over-budget routes: " + "; ".join(problems))
    return Routes(
        routes=sol.routes,
        objective=objective,
        unassigned=unassigned,
        method=method,
        runtime_s=time.perf_counter() - started,
    )
