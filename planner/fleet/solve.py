"""Stage 2 entry point: ``solve_routes(instance, method, ...) -> Routes``.

The methods are registered by name in ``planner.fleet.methods`` (``routing_method_names()``).
Every method routes each UAV's tasks by cheapest insertion and the directed local search on its exact
matrix, repairs budgets (eq. 5), and lists every task it could not place with the reason.
"""

from __future__ import annotations

import time

import numpy as np

from planner.fleet.feasibility import feasibility_mask, sortie_cost, surrogate_weights
from planner.fleet.instance import FORBIDDEN, FleetArrays, as_problem, to_arrays
from planner.fleet.methods import ROUTING_METHODS, SolveContext, routing_method, routing_method_names
from planner.fleet.objective import budget_violations, evaluate_routes
from planner.fleet.routing import build_route
from planner.fleet.solution import Solution, repair_budgets
from planner.model import FleetInstance, Routes, Unassigned
from planner.paths.travel import FleetProblem
from planner.progress import Progress, no_progress
from planner.settings import FleetSettings

METHODS = routing_method_names()


def canonical_method(method: str) -> str:
    """The method's canonical name; raises ``ValueError`` naming the choices for an unknown one."""
    return routing_method(method).name


def _impossible_reason(fa: FleetArrays, sortie: np.ndarray, i: int, names: list[str]) -> str:
    u = int(np.argmin(sortie[:, i]))
    if sortie[u, i] >= FORBIDDEN:
        return "no UAV can serve it within its budget: no UAV has an allowed depot->task->depot sortie"
    return (
        f"no UAV can serve it within its budget (eq. 12): its cheapest isolated sortie takes "
        f"{sortie[u, i]:.1f} s on {names[u]}, whose budget is {fa.budget[u]:.1f} s"
    )


def solve_routes(
    instance: FleetProblem | FleetInstance,
    method: str = "default",
    settings: FleetSettings | None = None,
    seed: int = 1,
    time_limit: float | None = None,
    progress: Progress = no_progress,
) -> Routes:
    """Assign and route every task of a fleet instance; one depot-to-depot route per UAV.

    Deterministic for (instance, method, settings, seed, time_limit): the time limit is turned into
    a fixed work budget once (``search.work_budget``), the clock never steers a decision. Stage 1's
    ``FleetProblem`` is used as it is; a contract ``FleetInstance`` (a file) is converted once.
    """
    started = time.perf_counter()
    chosen = routing_method(method)
    ctx = _context(as_problem(instance), settings, seed, time_limit, progress)
    progress("stage2", 0, 4)
    owner = chosen.assign(ctx)
    progress("stage2", 1, 4)
    fa = ctx.fa
    routes = [build_route(fa.arc[u], np.nonzero(owner == u)[0].tolist()) for u in range(fa.n_uavs)]
    sol = Solution.from_routes(fa, routes)
    repair_budgets(fa, sol, fa.beta, ctx.mask)
    progress("stage2", 2, 4)
    sol = chosen.refine(ctx, sol)
    progress("stage2", 3, 4)
    sol = chosen.search(ctx, sol)
    progress("stage2", 4, 4)
    return _routes(ctx, sol, chosen.name, time.perf_counter() - started)


def _context(
    instance: FleetProblem, settings: FleetSettings | None, seed: int, time_limit: float | None, progress: Progress
) -> SolveContext:
    """The checked inputs of one solve, with the mask, eq. 13 weights and the seeded random stream."""
    if seed < 0:
        raise ValueError(f"seed: must be >= 0 (got {seed})")
    if time_limit is not None and not time_limit > 0:
        raise ValueError(f"time_limit: must be a positive number of seconds (got {time_limit})")
    settings = settings or FleetSettings()
    fa = to_arrays(instance)
    mask = feasibility_mask(fa)
    rng = np.random.default_rng(seed)
    weights = surrogate_weights(fa, settings.lambda_)
    return SolveContext(instance, fa, mask, weights, settings, seed, time_limit, progress, rng)


def _routes(ctx: SolveContext, sol: Solution, method: str, runtime: float) -> Routes:
    """The contract's ``Routes``: every unplaced task with its reason, the objective, a budget check."""
    fa, mask, instance = ctx.fa, ctx.mask, ctx.instance
    names = list(instance.uavs or [f"uav[{u}]" for u in range(fa.n_uavs)])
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
    return Routes(routes=sol.routes, objective=objective, unassigned=unassigned, method=method, runtime_s=runtime)


__all__ = ["METHODS", "ROUTING_METHODS", "canonical_method", "routing_method_names", "solve_routes"]
