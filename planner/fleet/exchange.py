"""Exchange refinement between neighbouring UAVs (eq. 20-21), accepted on strict improvement of F.

A task is a *boundary* task of its UAV a towards UAV b when one of its ``k`` nearest tasks in the
plane belongs to b; a and b are then neighbours. Relocations of boundary tasks and swaps of
boundary tasks that are each other's near neighbours are screened by the marginal costs of eq. 20
(removal) and eq. 21 (cheapest insertion), priced through F; only promising ones are re-evaluated
exactly after re-optimising both routes, and one is taken only if F strictly drops and both routes
keep their budgets (eq. 5). The descent stops when no screened move improves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.fleet.instance import FleetArrays
from planner.fleet.routing import EPS, cost_of, improve, insertion_deltas, removal_gains
from planner.fleet.solution import Solution, delta_F

BATCH_FROM = 300
"""From this many tasks a screening round takes every improving move on routes it has not yet changed
(moves on disjoint routes do not interact), not only the first: one O(N k) screen per batch instead
of one per move (docs/scale.md). Below it one move a round, as the paper-size results were made."""


def nearest_tasks(y: NDArray[np.float64], k: int) -> NDArray[np.int64]:
    """(N+1, k) the k nearest other tasks of each task in the plane (row 0, the depot, unused)."""
    n1 = y.shape[0]
    k = max(0, min(k, n1 - 2))
    d = ((y[:, None, :] - y[None, :, :]) ** 2).sum(axis=2)
    d[:, 0] = np.inf
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1, kind="stable")[:, :k].astype(np.int64)


@dataclass(frozen=True)
class _Move:
    approx: float
    kind: str  # "relocate" | "swap"
    x: int
    a: int
    y: int
    b: int


def _screen(
    fa: FleetArrays, sol: Solution, knn: NDArray[np.int64], mask: NDArray[np.bool_]
) -> list[_Move]:
    owner = np.full(fa.n_tasks + 1, -1, dtype=np.int64)
    where: dict[int, int] = {}
    gain: dict[int, float] = {}
    for u, r in enumerate(sol.routes):
        g = removal_gains(fa.arc[u], r)
        for pos, x in enumerate(r[1:-1]):
            owner[x] = u
            where[x] = pos
            gain[x] = float(g[pos])
    beta = fa.beta
    moves: list[_Move] = []
    best_ins: dict[tuple[int, int], float] = {}

    def ins(x: int, b: int) -> float:
        key = (x, b)
        if key not in best_ins:
            best_ins[key] = float(insertion_deltas(fa.arc[b], sol.routes[b], x).min())  # eq. 21
        return best_ins[key]

    for x in range(1, fa.n_tasks + 1):
        a = int(owner[x])
        if a < 0:
            continue
        for yy in knn[x]:
            b = int(owner[yy])
            if b < 0 or b == a:
                continue
            if mask[b, x]:
                new_a = float(sol.cost[a]) - gain[x]  # eq. 20
                new_b = float(sol.cost[b]) + ins(x, b)
                if new_b <= fa.budget[b] + EPS:
                    d = delta_F(sol.cost, beta, {a: new_a, b: new_b})
                    if d < -EPS:
                        moves.append(_Move(d, "relocate", x, a, 0, b))
            if x < yy and mask[b, x] and mask[a, yy]:
                new_a = float(sol.cost[a]) - gain[x] + ins(int(yy), a)
                new_b = float(sol.cost[b]) - gain[int(yy)] + ins(x, b)
                d = delta_F(sol.cost, beta, {a: new_a, b: new_b})
                if d < -EPS:
                    moves.append(_Move(d, "swap", x, a, int(yy), b))
    unique = {(m.kind, m.x, m.y, m.b): m for m in moves}
    return sorted(unique.values(), key=lambda m: (m.approx, m.x, m.y, m.b))


def _insert_best(a_mat: NDArray[np.float64], route: list[int], x: int) -> list[int]:
    k = int(np.argmin(insertion_deltas(a_mat, route, x)))
    return [*route[:k + 1], x, *route[k + 1:]]


def _try(fa: FleetArrays, sol: Solution, move: _Move) -> tuple[list[int], list[int], float, float] | None:
    a, b = move.a, move.b
    ra = [t for t in sol.routes[a] if t != move.x]
    rb = list(sol.routes[b])
    if move.kind == "swap":
        rb = [t for t in rb if t != move.y]
        ra = _insert_best(fa.arc[a], ra, move.y)
    rb = _insert_best(fa.arc[b], rb, move.x)
    ra, rb = improve(fa.arc[a], ra), improve(fa.arc[b], rb)
    ca, cb = cost_of(fa.arc[a], ra), cost_of(fa.arc[b], rb)
    if ca > fa.budget[a] + EPS or cb > fa.budget[b] + EPS:
        return None
    return ra, rb, ca, cb


def exchange_refinement(
    fa: FleetArrays,
    sol: Solution,
    y: NDArray[np.float64],
    mask: NDArray[np.bool_],
    *,
    neighbours: int = 6,
    screened: int = 30,
    max_rounds: int = 10_000,
    keep_makespan: bool = True,
) -> int:
    """Improve ``sol`` in place by boundary relocations and swaps; returns the number of moves taken.

    With ``keep_makespan`` a move must also not lengthen the longest route, so the refinement trades
    total cost only against balance, never balance away (the paper's refinement shortens the makespan).
    """
    knn = nearest_tasks(y, neighbours)
    batch = fa.n_tasks >= BATCH_FROM
    if batch:
        screened = max(screened, screened * fa.n_tasks // 240)
    taken = 0
    for _ in range(max_rounds):
        improved = False
        busy: set[int] = set()
        for move in _screen(fa, sol, knn, mask)[:screened]:
            if move.a in busy or move.b in busy:
                continue  # a route this round changed: the screened move is stale
            current = sol.objective(fa.beta)
            result = _try(fa, sol, move)
            if result is None:
                continue
            ra, rb, ca, cb = result
            if keep_makespan and max(ca, cb) > float(sol.cost.max()) + EPS:
                continue
            if delta_F(sol.cost, fa.beta, {move.a: ca, move.b: cb}) < -EPS * max(1.0, current):
                sol.routes[move.a], sol.routes[move.b] = ra, rb
                sol.cost[move.a], sol.cost[move.b] = ca, cb
                taken += 1
                improved = True
                if not batch:
                    break
                busy.update((move.a, move.b))
        if not improved:
            break
    return taken
