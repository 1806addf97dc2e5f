"""The fleet instance as numpy arrays, validated once, in the form every stage-2 routine uses.

``arc[u, p, q] = c_u(p, q) + s_q`` folds the service time of the head node into the arc, so a route's
cost C_u of eq. 4 is the plain sum of its arcs (s_0 = 0 at the depot). A forbidden transition
(``None`` in the contract) becomes the large finite value ``FORBIDDEN`` rather than infinity, so that
prefix-sum differences stay finite; every budget is capped far below it, hence a route that uses a
forbidden arc can never be budget-feasible.

The matrices are stored once per kind of UAV (``planner.fleet.kinds``): stage 1's ``FleetProblem``
arrives shared (``SharedTravelTimes``); a ``FleetInstance`` read from JSON becomes one through
``FleetProblem.from_instance`` (``as_problem``), which shares its identical matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.fleet.kinds import PerUav
from planner.model import FleetInstance
from planner.paths.travel import FleetProblem

FORBIDDEN = 1.0e9
"""Stand-in cost of a forbidden transition, seconds (about 31 years)."""

BUDGET_CAP = 1.0e8
"""Budgets above this are treated as this (still over three years of flight)."""


class InstanceError(ValueError):
    """A fleet instance that is well-shaped JSON but not a usable instance; names the field."""


@dataclass(frozen=True)
class FleetArrays:
    """Numpy view of a ``FleetInstance``: M UAVs, N tasks, nodes 0..N with 0 the depot."""

    n_tasks: int
    n_uavs: int
    beta: float
    travel: PerUav  # (M, N+1, N+1) c_u(p, q), FORBIDDEN where not allowed (stored per kind)
    arc: PerUav  # (M, N+1, N+1) c_u(p, q) + s_q, FORBIDDEN where not allowed (stored per kind)
    service: NDArray[np.float64]  # (N+1,) s_i, 0 at the depot
    budget: NDArray[np.float64]  # (M,) B_u, capped at BUDGET_CAP
    allowed: PerUav  # (M, N+1, N+1) transition allowed (stored per kind)

    @property
    def tasks(self) -> range:
        return range(1, self.n_tasks + 1)


def as_problem(instance: FleetProblem | FleetInstance) -> FleetProblem:
    """Stage 2's input: stage 1's ``FleetProblem`` as it is, a contract ``FleetInstance`` converted."""
    return instance if isinstance(instance, FleetProblem) else FleetProblem.from_instance(instance)


def to_arrays(instance: FleetProblem | FleetInstance) -> FleetArrays:
    """Validate the numbers of an instance (shapes are checked by the model) and build the arrays."""
    problem = as_problem(instance)
    m, n1 = problem.n_uavs, problem.n_tasks + 1
    service = problem.service
    if np.any(service < 0):
        i = int(np.argmax(service < 0))
        raise InstanceError(f"service_time[{i}]: must be >= 0 (got {service[i]})")
    if service[0] != 0:
        raise InstanceError(f"service_time[0]: the depot's service time must be 0 (got {service[0]})")
    budget = problem.budget
    if np.any(budget < 0):
        u = int(np.argmax(budget < 0))
        raise InstanceError(f"budget[{u}]: must be >= 0 (got {budget[u]})")
    shared = problem.times
    travel = shared.times.copy()
    kind = shared.kind
    allowed = ~np.isnan(travel)
    bad = allowed & ~(travel >= 0)
    if np.any(bad):
        k, p, q = (int(v) for v in np.argwhere(bad)[0])
        u = int(np.argmax(kind == k))  # the first UAV of that kind
        raise InstanceError(f"cost[{u}][{p}][{q}]: must be a number >= 0 or null (got {travel[k, p, q]})")
    travel[~allowed] = FORBIDDEN
    # The diagonal is never flown; the idle route [0, 0] costs nothing.
    idx = np.arange(n1)
    travel[:, idx, idx] = 0.0
    allowed[:, idx, idx] = True
    arc = travel + service[None, None, :]
    arc[~allowed] = FORBIDDEN
    arc[:, idx, idx] = 0.0
    return FleetArrays(
        n_tasks=problem.n_tasks,
        n_uavs=m,
        beta=problem.beta,
        travel=PerUav(travel, kind),
        arc=PerUav(arc, kind),
        service=service,
        budget=np.minimum(budget, BUDGET_CAP),
        allowed=PerUav(allowed, kind),
    )
