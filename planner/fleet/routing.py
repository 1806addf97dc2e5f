"""One UAV's depot-to-depot route on its exact directed matrix: cheapest insertion, then local search.

Every move is costed on the asymmetric arcs it creates and destroys. A reversed segment is re-costed
with its backward arcs: with prefix sums ``F`` of the forward arcs and ``B`` of the backward arcs of
the route, the segment r[i..j] costs ``F[j] - F[i]`` forwards and ``B[j] - B[i]`` reversed, so each
candidate's delta is O(1) and a whole neighbourhood is one vectorised numpy expression.

``A`` below is always one UAV's service-folded arc matrix (``FleetArrays.arc[u]``); a route is a
list ``[0, i1, ..., ik, 0]``.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

Matrix = NDArray[np.float64]
IntArray = NDArray[np.int64]

EPS = 1e-9
"""A move must improve the route by more than this (seconds) to be taken."""

MAX_SEGMENT = 3
"""Longest segment moved by or-opt."""


def cost_of(a: Matrix, route: list[int]) -> float:
    """Sum of the route's arcs (C_u of eq. 4 on the service-folded matrix)."""
    r = np.asarray(route)
    return float(a[r[:-1], r[1:]].sum())


def insertion_deltas(a: Matrix, route: list[int], x: int) -> NDArray[np.float64]:
    """Cost increase of inserting task x on each arc of the route (eq. 21 before the min)."""
    r = np.asarray(route)
    return np.asarray(a[r[:-1], x] + a[x, r[1:]] - a[r[:-1], r[1:]], dtype=np.float64)


def removal_gains(a: Matrix, route: list[int]) -> NDArray[np.float64]:
    """Cost saved by removing each task of the route (eq. 20), one entry per task in order."""
    r = np.asarray(route)
    return np.asarray(a[r[:-2], r[1:-1]] + a[r[1:-1], r[2:]] - a[r[:-2], r[2:]], dtype=np.float64)


def cheapest_insertion(a: Matrix, tasks: Iterable[int]) -> list[int]:
    """Build a route by repeatedly inserting the task whose cheapest insertion is cheapest overall."""
    left = np.array(sorted(tasks), dtype=np.int64)
    route = [0, 0]
    while left.size:
        r = np.asarray(route)
        frm, to = r[:-1], r[1:]
        delta = a[frm[None, :], left[:, None]] + a[left[:, None], to[None, :]] - a[frm, to][None, :]
        k = int(np.argmin(delta))
        t, pos = divmod(k, delta.shape[1])
        route.insert(pos + 1, int(left[t]))
        left = np.delete(left, t)
    return route


@lru_cache(maxsize=256)
def _two_opt_pairs(n: int) -> tuple[IntArray, IntArray]:
    i, j = np.triu_indices(n, k=1)
    return (i + 1).astype(np.int64), (j + 1).astype(np.int64)


@lru_cache(maxsize=256)
def _swap_pairs(n: int) -> tuple[IntArray, IntArray]:
    i, j = np.triu_indices(n, k=2)
    return (i + 1).astype(np.int64), (j + 1).astype(np.int64)


@lru_cache(maxsize=1024)
def _or_opt_pairs(n: int, length: int) -> tuple[IntArray, IntArray]:
    """(segment start i, insertion arc k) with the arc k -> k+1 not touching the segment."""
    starts = np.arange(1, n - length + 2)
    arcs = np.arange(0, n + 1)
    i, k = np.meshgrid(starts, arcs, indexing="ij")
    keep = (k < i - 1) | (k > i + length - 1)
    return i[keep].astype(np.int64), k[keep].astype(np.int64)


def _best_move(a: Matrix, r: IntArray) -> tuple[float, tuple[str, int, int, int, bool]]:
    """The best improving 2-opt, or-opt (with reversal) or swap move of route r, and its delta."""
    n = r.size - 2
    fwd = a[r[:-1], r[1:]]
    bwd = a[r[1:], r[:-1]]
    pf = np.concatenate(([0.0], np.cumsum(fwd)))
    pb = np.concatenate(([0.0], np.cumsum(bwd)))
    best = -EPS
    move: tuple[str, int, int, int, bool] = ("none", 0, 0, 0, False)

    i, j = _two_opt_pairs(n)
    d = a[r[i - 1], r[j]] + (pb[j] - pb[i]) + a[r[i], r[j + 1]] - (fwd[i - 1] + (pf[j] - pf[i]) + fwd[j])
    if d.size:
        k = int(np.argmin(d))
        if d[k] < best:
            best, move = float(d[k]), ("2opt", int(i[k]), int(j[k]), 0, False)

    i, j = _swap_pairs(n)
    if i.size:
        x, y = r[i], r[j]
        old = fwd[i - 1] + fwd[i] + fwd[j - 1] + fwd[j]
        new = a[r[i - 1], y] + a[y, r[i + 1]] + a[r[j - 1], x] + a[x, r[j + 1]]
        d = new - old
        k = int(np.argmin(d))
        if d[k] < best:
            best, move = float(d[k]), ("swap", int(i[k]), int(j[k]), 0, False)

    for length in range(1, min(MAX_SEGMENT, n - 1) + 1):
        si, sk = _or_opt_pairs(n, length)
        last = si + length - 1
        s0, sl = r[si], r[last]
        gain = fwd[si - 1] + fwd[last] - a[r[si - 1], r[last + 1]]
        rk, rk1 = r[sk], r[sk + 1]
        d = a[rk, s0] + a[sl, rk1] - fwd[sk] - gain
        m = int(np.argmin(d))
        if d[m] < best:
            best, move = float(d[m]), ("oropt", int(si[m]), int(sk[m]), length, False)
        if length > 1:
            d = a[rk, sl] + a[s0, rk1] - fwd[sk] + (pb[last] - pb[si]) - (pf[last] - pf[si]) - gain
            m = int(np.argmin(d))
            if d[m] < best:
                best, move = float(d[m]), ("oropt", int(si[m]), int(sk[m]), length, True)
    return best, move


def _apply(route: list[int], move: tuple[str, int, int, int, bool]) -> list[int]:
    kind, i, j, length, rev = move
    if kind == "2opt":
        return route[:i] + route[i : j + 1][::-1] + route[j + 1 :]
    if kind == "swap":
        out = list(route)
        out[i], out[j] = out[j], out[i]
        return out
    seg = route[i : i + length]
    if rev:
        seg = seg[::-1]
    k = j
    if k < i - 1:
        return route[: k + 1] + seg + route[k + 1 : i] + route[i + length :]
    return route[:i] + route[i + length : k + 1] + seg + route[k + 1 :]


def improve(a: Matrix, route: list[int], max_moves: int = 10_000) -> list[int]:
    """Best-improvement descent over directed 2-opt, or-opt (segments 1-3, either direction), swap."""
    if len(route) <= 3:
        return list(route)
    current = list(route)
    for _ in range(max_moves):
        _delta, move = _best_move(a, np.asarray(current, dtype=np.int64))
        if move[0] == "none":
            break
        candidate = _apply(current, move)
        # Guard against round-off in prefix differences: take the move only if it truly improves.
        if cost_of(a, candidate) >= cost_of(a, current) - EPS:
            break
        current = candidate
    return current


def build_route(a: Matrix, tasks: Iterable[int]) -> list[int]:
    """Cheapest insertion followed by the local search: the paper's per-UAV route construction."""
    return improve(a, cheapest_insertion(a, tasks))
