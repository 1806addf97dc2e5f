"""Bench-only reference: OR-Tools' routing solver on a fleet instance with F (eq. 6) as its objective.

One transit callback per vehicle (its own directed matrix, service time of the tail node folded in,
which sums to the same route cost as eq. 4), a time dimension whose per-vehicle capacity is the
budget (eq. 5), arc costs of every vehicle, and a global span cost of beta on that dimension. Each
route starts at time 0, so the global span is the latest return, max C_u, and the solver minimises
sum C_u + beta max C_u. Times are integer milliseconds; the arc cost is scaled so that beta times
the scale is an integer coefficient. Guided local search within the given time limit.
"""

from __future__ import annotations

import time
from fractions import Fraction

from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from planner.fleet import evaluate_routes
from planner.model import FleetInstance, Routes

MS = 1000  # time unit: milliseconds


def solve_ortools(instance: FleetInstance, time_limit: float) -> Routes:
    """OR-Tools GLS for ``time_limit`` seconds; returns routes in the contract form with their F."""
    started = time.perf_counter()
    manager = pywrapcp.RoutingIndexManager(instance.n_tasks + 1, instance.n_uavs, 0)
    routing = pywrapcp.RoutingModel(manager)
    _add_costs(instance, manager, routing)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.FromMilliseconds(max(1, int(time_limit * 1000)))
    solution = routing.SolveWithParameters(params)
    if solution is None:
        raise RuntimeError("OR-Tools found no feasible solution")
    routes = []
    for u in range(instance.n_uavs):
        index, route = routing.Start(u), [0]
        index = solution.Value(routing.NextVar(index))
        while not routing.IsEnd(index):
            route.append(manager.IndexToNode(index))
            index = solution.Value(routing.NextVar(index))
        routes.append([*route, 0])
    return Routes(
        routes=routes,
        objective=evaluate_routes(instance, routes),
        method=f"ortools-{time_limit:g}s",
        runtime_s=time.perf_counter() - started,
    )


def _add_costs(
    instance: FleetInstance, manager: pywrapcp.RoutingIndexManager, routing: pywrapcp.RoutingModel
) -> None:
    """Each UAV's arc costs and the time dimension (budgets as capacities, beta x makespan as the span cost),
    in integer milliseconds: F x denominator(beta) = arc + numerator(beta) x span."""
    beta = Fraction(instance.beta).limit_denominator(100)
    arc_scale, span_coef = beta.denominator, beta.numerator
    big = int(max(instance.budget) * MS) + 1
    callbacks = []
    for u in range(instance.n_uavs):
        matrix = [
            [
                0 if p == q else (big if c is None else round((c + instance.service_time[p]) * MS))
                for q, c in enumerate(row)
            ]
            for p, row in enumerate(instance.cost[u])
        ]

        def transit(i: int, j: int, mat: list[list[int]] = matrix) -> int:
            return int(mat[manager.IndexToNode(i)][manager.IndexToNode(j)])

        def arc(i: int, j: int, mat: list[list[int]] = matrix) -> int:
            return int(arc_scale * mat[manager.IndexToNode(i)][manager.IndexToNode(j)])

        t_idx = routing.RegisterTransitCallback(transit)
        a_idx = routing.RegisterTransitCallback(arc)
        callbacks.append(t_idx)
        routing.SetArcCostEvaluatorOfVehicle(a_idx, u)
    capacities = [int(b * MS) for b in instance.budget]
    routing.AddDimensionWithVehicleTransitAndCapacity(callbacks, 0, capacities, True, "time")
    routing.GetDimensionOrDie("time").SetGlobalSpanCostCoefficient(span_coef)
