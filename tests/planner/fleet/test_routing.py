"""Route construction and directed local search on asymmetric matrices."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.fleet.routing import cheapest_insertion, cost_of, improve, insertion_deltas, removal_gains


def _asym(rng: np.random.Generator, n1: int) -> np.ndarray:
    pts = rng.uniform(0, 100, (n1, 2))
    base = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    a = base + rng.uniform(0, 40, (n1, n1))  # a strongly direction-dependent extra
    np.fill_diagonal(a, 0.0)
    return a


def _neighbours(route: list[int]) -> list[list[int]]:
    """Every 2-opt reversal, swap and or-opt (1-3, either direction) neighbour, brute force."""
    inner = route[1:-1]
    n = len(inner)
    out = []
    for i, j in itertools.combinations(range(n), 2):
        out.append(inner[:i] + inner[i : j + 1][::-1] + inner[j + 1 :])
        s = list(inner)
        s[i], s[j] = s[j], s[i]
        out.append(s)
    for length in (1, 2, 3):
        for i in range(n - length + 1):
            seg = inner[i : i + length]
            rest = inner[:i] + inner[i + length :]
            for k in range(len(rest) + 1):
                for piece in (seg, seg[::-1]):
                    out.append(rest[:k] + piece + rest[k:])
    return [[0, *r, 0] for r in out]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 9))
def test_improve_reaches_a_local_optimum_of_every_move(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    a = _asym(rng, n + 1)
    start = [0, *rng.permutation(np.arange(1, n + 1)).tolist(), 0]
    best = improve(a, start)
    assert sorted(best[1:-1]) == list(range(1, n + 1)) and best[0] == best[-1] == 0
    assert cost_of(a, best) <= cost_of(a, start) + 1e-9
    for nb in _neighbours(best):
        assert cost_of(a, nb) >= cost_of(a, best) - 1e-6


def test_reversed_segment_is_recosted_on_the_backward_arcs() -> None:
    # Going round 1 -> 2 -> 3 is cheap one way and dear the other way.
    a = np.full((4, 4), 100.0)
    np.fill_diagonal(a, 0.0)
    for p, q in [(0, 1), (1, 2), (2, 3), (3, 0)]:
        a[p, q] = 1.0
    forward, backward = [0, 1, 2, 3, 0], [0, 3, 2, 1, 0]
    assert cost_of(a, forward) == 4.0 and cost_of(a, backward) == 400.0
    assert improve(a, backward) == forward
    assert cheapest_insertion(a, [3, 1, 2]) == forward


def test_marginal_costs_of_eq_20_and_21() -> None:
    a = np.arange(16, dtype=float).reshape(4, 4)
    route = [0, 1, 2, 0]
    # eq. 20: removing 1 between 0 and 2 saves c01 + c12 - c02.
    assert removal_gains(a, route).tolist() == [a[0, 1] + a[1, 2] - a[0, 2], a[1, 2] + a[2, 0] - a[1, 0]]
    # eq. 21 before the min: inserting 3 on each arc.
    expect = [a[0, 3] + a[3, 1] - a[0, 1], a[1, 3] + a[3, 2] - a[1, 2], a[2, 3] + a[3, 0] - a[2, 0]]
    assert insertion_deltas(a, route, 3).tolist() == expect
