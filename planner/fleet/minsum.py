"""The min-sum core of ``default``: PyVRP's iterated local search on the sum of route costs.

PyVRP (a well-kept state-of-the-art VRP solver) minimises sum C_u under each UAV's budget: one
routing profile per UAV carrying its own directed matrix, service times folded into the arcs as in
``FleetArrays.arc``, integer milliseconds, the budget as the shift duration less a rounding margin.
Every task some UAV can serve is an optional client with a prize far above any route cost, so a
fleet that cannot cover every task still gets a solution (the rest stay unassigned, with reasons).
The makespan term of F is left to our own moves on top (``search``). PyVRP stops after a fixed
iteration count, so the result depends only on the seed.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pyvrp
from numpy.typing import NDArray
from pyvrp.stop import MaxIterations

from planner.fleet.instance import FleetArrays
from planner.fleet.solution import FLEET_BUDGET_REASON, Solution

MS = 1000.0


def minsum_pyvrp(
    fa: FleetArrays,
    mask: NDArray[np.bool_],
    iterations: int,
    seed: int,
    *,
    optional: bool = False,
    makespan_cap: float | None = None,
) -> Solution:
    """Min-sum routes by PyVRP within the budgets (and ``makespan_cap`` if given)."""
    servable = [int(i) for i in np.nonzero(mask.any(axis=0))[0]]
    locations = [0, *servable]  # PyVRP location k is our node locations[k]
    caps = fa.budget if makespan_cap is None else np.minimum(fa.budget, makespan_cap)
    data = _problem_data(fa, locations, caps, optional)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PyVRP warns while its penalties adapt; feasibility is checked below
        result = pyvrp.solve(data, stop=MaxIterations(max(1, iterations)), seed=seed, display=False)
    routes: list[list[int]] = [[0, 0] for _ in range(fa.n_uavs)]
    if result.best.is_feasible():
        for r in result.best.routes():
            visits = [locations[int(a.idx) + 1] for a in r.schedule() if a.is_client()]
            routes[int(r.vehicle_type())] = [0, *visits, 0]
    sol = Solution.from_routes(fa, routes)
    placed = {i for r in routes for i in r[1:-1]}
    sol.unassigned = {i: FLEET_BUDGET_REASON for i in servable if i not in placed}
    return sol


def _problem_data(
    fa: FleetArrays, locations: list[int], caps: NDArray[np.float64], optional: bool
) -> pyvrp.ProblemData:
    """PyVRP's problem on our nodes ``locations``: integer-millisecond arcs, one vehicle per UAV with
    its budget ``caps`` as shift duration, the tasks as clients (optional, with a prize, if asked)."""
    n1 = fa.n_tasks + 1
    sub = np.ix_(locations, locations)
    # One routing profile per kind of UAV (they share their matrix), not one per UAV.
    matrices: list[Any] = [np.ascontiguousarray(np.rint(a[sub] * MS).astype(np.int64)) for a in fa.arc.data]
    prize = int(min(np.iinfo(np.int64).max // (4 * max(n1, 1)), 1e3 * MS * (1 + float(fa.budget.max()))))
    return pyvrp.ProblemData(
        locations=[pyvrp.Location(x=0, y=0) for _ in locations],
        clients=[
            pyvrp.Client(location=k, prize=prize if optional else 0, required=not optional)
            for k in range(1, len(locations))
        ],
        depots=[pyvrp.Depot(location=0)],
        vehicle_types=[
            pyvrp.VehicleType(
                num_available=1,
                shift_duration=max(0, int(np.floor(cap * MS)) - n1),  # margin for per-arc rounding
                profile=int(fa.arc.kind[u]),
                unit_distance_cost=1,
            )
            for u, cap in enumerate(caps)
        ],
        distance_matrices=matrices,
        duration_matrices=matrices,
    )
