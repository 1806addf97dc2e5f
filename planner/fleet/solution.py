"""A fleet solution under construction: routes, their costs, the tasks not yet placed, and F (eq. 6).

The fleet-level moves (cheapest feasible insertion anywhere, budget repair) live here because every
method shares them. ``delta_F`` is makespan-aware: it prices a change of some route costs through
both terms of F, using the largest cost among the routes that do not change.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.fleet.instance import FleetArrays
from planner.fleet.routing import EPS, cost_of, improve, removal_gains


@dataclass
class Solution:
    """Routes in fleet order (``[0, ..., 0]``), their costs C_u, and unplaced tasks with reasons."""

    routes: list[list[int]]
    cost: NDArray[np.float64]
    unassigned: dict[int, str] = field(default_factory=dict)

    @classmethod
    def from_routes(cls, fa: FleetArrays, routes: list[list[int]]) -> Solution:
        cost = np.array([cost_of(fa.arc[u], r) for u, r in enumerate(routes)], dtype=np.float64)
        return cls([list(r) for r in routes], cost)

    def copy(self) -> Solution:
        return Solution([list(r) for r in self.routes], self.cost.copy(), dict(self.unassigned))

    def objective(self, beta: float) -> float:
        """F of eq. 6 on the current route costs."""
        return float(self.cost.sum() + beta * self.cost.max())

    def key(self, beta: float) -> tuple[int, float]:
        """Lexicographic quality: fewer unplaced tasks first, then lower F."""
        return (len(self.unassigned), self.objective(beta))

    def set_route(self, fa: FleetArrays, u: int, route: list[int]) -> None:
        self.routes[u] = route
        self.cost[u] = cost_of(fa.arc[u], route)

    def feasible(self, fa: FleetArrays) -> bool:
        return bool(np.all(self.cost <= fa.budget + EPS))


def delta_F(cost: NDArray[np.float64], beta: float, changed: dict[int, float]) -> float:
    """Change of F if the routes in ``changed`` took the given costs and the others stayed."""
    rest = max((c for u, c in enumerate(cost.tolist()) if u not in changed), default=0.0)  # np.delete: 10x slower
    new_max = max(rest, *changed.values())
    return sum(c - float(cost[u]) for u, c in changed.items()) + beta * (new_max - float(cost.max()))


class InsertionTable:
    """Every arc of every route as flat arrays, to price inserting one task everywhere at once."""

    def __init__(self, fa: FleetArrays, sol: Solution, allowed_uavs: NDArray[np.bool_] | None = None):
        self.fa = fa
        self.sol = sol
        self.allowed_uavs = allowed_uavs
        self.all_allowed = allowed_uavs is None or bool(allowed_uavs[:, 1:].all())
        self.rebuild()

    def rebuild(self) -> None:
        frm: list[int] = []
        to: list[int] = []
        uav: list[int] = []
        pos: list[int] = []
        start = [0]
        for u, r in enumerate(self.sol.routes):
            k = len(r) - 1
            frm.extend(r[:-1])
            to.extend(r[1:])
            uav.extend([u] * k)
            pos.extend(range(k))
            start.append(start[-1] + k)
        n, cap = len(frm), len(frm) + self.fa.n_tasks + 1
        self.n = n
        self._frm = np.zeros(cap, dtype=np.int64)
        self._to = np.zeros(cap, dtype=np.int64)
        self._uav = np.zeros(cap, dtype=np.int64)
        self._pos = np.zeros(cap, dtype=np.int64)
        self._frm[:n], self._to[:n], self._uav[:n], self._pos[:n] = frm, to, uav, pos
        self.start = np.array(start, dtype=np.int64)  # route u's arcs are start[u] .. start[u+1]-1
        self._base = np.zeros(cap)
        self._base[:n] = self.fa.arc[self._uav[:n], self._frm[:n], self._to[:n]]
        self._views()

    def _views(self) -> None:
        n = self.n
        self.frm, self.to, self.uav = self._frm[:n], self._to[:n], self._uav[:n]
        self.pos, self.base = self._pos[:n], self._base[:n]

    def deltas(
        self, xs: NDArray[np.int64], beta: float, rng: np.random.Generator | None = None, blink: float = 0.0
    ) -> NDArray[np.float64]:
        """(len(xs), arcs) change of F for inserting each task on each arc; inf where infeasible."""
        fa, cost = self.fa, self.sol.cost
        x = xs[:, None]
        delta = fa.arc[self.uav, self.frm, x] + fa.arc[self.uav, x, self.to] - self.base
        new_cost = cost[self.uav] + delta
        top = int(np.argmax(cost))
        rest = np.full(fa.n_uavs, cost[top])
        if fa.n_uavs > 1:
            masked = cost.copy()
            masked[top] = -np.inf
            rest[top] = masked.max()
        else:
            rest[top] = 0.0
        d_f = delta + beta * (np.maximum(new_cost, rest[self.uav]) - cost[top])
        bad = new_cost > fa.budget[self.uav] + EPS
        if self.allowed_uavs is not None and not self.all_allowed:
            bad |= ~self.allowed_uavs[self.uav[None, :], x]
        if blink > 0 and rng is not None:
            bad |= rng.random(d_f.shape) < blink
        d_f[bad] = np.inf
        return np.asarray(d_f, dtype=np.float64)

    def best(
        self, x: int, beta: float, rng: np.random.Generator | None = None, blink: float = 0.0
    ) -> tuple[float, int, int] | None:
        """(delta F, UAV, arc position) of the cheapest budget-feasible insertion of x, or None."""
        d_f = self.deltas(np.array([x], dtype=np.int64), beta, rng, blink)[0]
        k = int(np.argmin(d_f))
        if not np.isfinite(d_f[k]):
            return None
        return float(d_f[k]), int(self.uav[k]), int(self.pos[k])

    def insert(self, x: int, u: int, pos: int) -> None:
        """Insert x on arc ``pos`` of route u, updating the flat arrays in place of a rebuild."""
        a = self.fa.arc[u]
        self.sol.routes[u].insert(pos + 1, x)
        k = int(self.start[u]) + pos
        head, tail = int(self.frm[k]), int(self.to[k])
        self.to[k] = x
        self.base[k] = a[head, x]
        n = self.n
        for arr, value in (
            (self._frm, x), (self._to, tail), (self._uav, u), (self._pos, pos + 1), (self._base, a[x, tail])
        ):
            arr[k + 2 : n + 1] = arr[k + 1 : n]
            arr[k + 1] = value
        self.n = n + 1
        self._views()
        self.start[u + 1 :] += 1
        end = int(self.start[u + 1])
        self.pos[k + 2 : end] += 1
        self.sol.cost[u] = float(self.base[self.start[u] : end].sum())


FLEET_BUDGET_REASON = (
    "no UAV can add it to its route within its budget (eq. 5): the fleet's endurance cannot cover "
    "every task"
)


def insert_unassigned(fa: FleetArrays, sol: Solution, beta: float, mask: NDArray[np.bool_]) -> None:
    """Place unplaced tasks one at a time, always the one of least cheapest feasible change of F."""
    table = InsertionTable(fa, sol, mask)
    pending = np.array(sorted(sol.unassigned), dtype=np.int64)
    while pending.size:
        d_f = table.deltas(pending, beta)
        k = int(np.argmin(d_f))
        t, arc = divmod(k, d_f.shape[1])
        if not np.isfinite(d_f[t, arc]):
            break
        x = int(pending[t])
        table.insert(x, int(table.uav[arc]), int(table.pos[arc]))
        del sol.unassigned[x]
        pending = np.delete(pending, t)


def repair_budgets(fa: FleetArrays, sol: Solution, beta: float, mask: NDArray[np.bool_]) -> None:
    """Make every route keep its budget: move out the tasks that save most, re-place them elsewhere.

    A task that fits nowhere is listed unassigned with ``FLEET_BUDGET_REASON``; nothing is dropped.
    """
    for u in range(fa.n_uavs):
        while sol.cost[u] > fa.budget[u] + EPS and len(sol.routes[u]) > 2:
            route = sol.routes[u]
            k = int(np.argmax(removal_gains(fa.arc[u], route)))
            x = route[k + 1]
            sol.set_route(fa, u, route[: k + 1] + route[k + 2 :])
            sol.unassigned[x] = FLEET_BUDGET_REASON
            if sol.cost[u] <= fa.budget[u] + EPS:
                sol.set_route(fa, u, improve(fa.arc[u], sol.routes[u]))
    insert_unassigned(fa, sol, beta, mask)
