"""The fleet objective F of eq. 6 and its parts, recomputed from the instance as given.

``evaluate_routes`` deliberately reads stage 1's travel times and service times, not the solver's
arrays (``FleetArrays``, with service folded into the arcs), so that it is an independent check of
what the solver reports.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

from planner.fleet.instance import as_problem
from planner.model import FleetInstance, ObjectiveValue
from planner.paths.travel import FleetProblem


def route_cost(instance: FleetProblem | FleetInstance, uav: int, route: Sequence[int]) -> float:
    """C_u of eq. 4: travel of every arc plus service of every visited task; [0, 0] costs 0."""
    if len(route) < 2 or route[0] != 0 or route[-1] != 0:
        raise ValueError(f"routes[{uav}]: must start and end at the depot 0 (got {list(route)})")
    if len(route) == 2:
        return 0.0
    problem = as_problem(instance)
    matrix = problem.times.matrix(uav)
    service = problem.service
    total = 0.0
    for p, q in itertools.pairwise(route):
        c = float(matrix[p, q])
        if c != c:
            raise ValueError(f"routes[{uav}]: transition {p}->{q} is forbidden for this UAV")
        total += c + float(service[q])
    return total


def objective_of(costs: Sequence[float], beta: float) -> ObjectiveValue:
    """F = sum C_u + beta max C_u (eq. 6), with the makespan, total cost and CV of the route costs.

    The imbalance CV is the population standard deviation of C_u over all M UAVs (idle ones count
    as 0) divided by their mean; 0 when every UAV is idle.
    """
    m = len(costs)
    total = math.fsum(costs)
    makespan = max(costs) if m else 0.0
    mean = total / m if m else 0.0
    cv = 0.0
    if mean > 0:
        cv = math.sqrt(math.fsum((c - mean) ** 2 for c in costs) / m) / mean
    return ObjectiveValue(F=total + beta * makespan, makespan=makespan, total_cost=total, imbalance_cv=cv)


def evaluate_routes(instance: FleetProblem | FleetInstance, routes: list[list[int]]) -> ObjectiveValue:
    """Independent recomputation of F, makespan, total cost and imbalance CV for routes in fleet order.

    Raises ``ValueError`` on a malformed solution: wrong number of routes, a route not depot to
    depot, an unknown or repeated task, or a forbidden transition. Budgets are not checked here
    (see ``budget_violations``).
    """
    problem = as_problem(instance)
    if len(routes) != problem.n_uavs:
        raise ValueError(f"routes: expected {problem.n_uavs} routes (one per UAV), got {len(routes)}")
    seen: set[int] = set()
    for u, route in enumerate(routes):
        for i in route[1:-1]:
            if not 1 <= i <= problem.n_tasks:
                raise ValueError(f"routes[{u}]: {i} is not a task node (1..{problem.n_tasks})")
            if i in seen:
                raise ValueError(f"routes[{u}]: task {i} is visited more than once")
            seen.add(i)
    costs = [route_cost(problem, u, r) for u, r in enumerate(routes)]
    return objective_of(costs, problem.beta)


def budget_violations(
    instance: FleetProblem | FleetInstance, routes: list[list[int]], tol: float = 1e-9
) -> list[str]:
    """Every route whose cost exceeds its UAV's budget (eq. 5), as readable messages."""
    problem = as_problem(instance)
    out = []
    for u, route in enumerate(routes):
        c = route_cost(problem, u, route)
        if c > float(problem.budget[u]) * (1 + tol) + tol:
            out.append(f"routes[{u}]: cost {c:.3f} s exceeds budget {problem.budget[u]:.3f} s")
    return out
