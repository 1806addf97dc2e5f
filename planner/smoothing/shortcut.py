"""Certified string pulling of a raw leg inside its clearance corridor (before the adaptive fit).

A metaheuristic raw path (the paper engine's) wanders: its waypoints zigzag inside open space, so a
spline that stays near it keeps most of that detour. String pulling removes it: the raw path is
resampled densely and, from each kept point, the farthest later point whose straight segment keeps
``clearance`` (stage 1's exact segment query) is joined directly. Repeated on the pulled polyline,
it tends to the taut string of the raw path's corridor: the shortest path that keeps ``clearance``
(the shortest certified path there when ``clearance`` is the margin). Every kept segment is
certified by that query, and the region check is free: the flight region is a box under a ceiling
(convex), so a segment between two of the raw path's points stays in it.

The world is the planner's ``ClearanceWorld`` (its ``segment_is_clear`` query).
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from planner.smoothing.curve import dedupe
from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

RESOLUTION = 0.01  # metres: segments this close to the threshold count as blocked (conservative)


def length(poly: FloatArray) -> float:
    """Length of a polyline."""
    return float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())


def densify(poly: FloatArray, step: float) -> FloatArray:
    """The polyline with points added so that no piece is longer than ``step`` (vertices kept)."""
    out = [poly[:1]]
    for a, b in itertools.pairwise(poly):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        t = np.arange(1, k + 1, dtype=np.float64)[:, None] / k
        out.append(a + t * (b - a))
    return np.vstack(out)


def pull(points: FloatArray, world: ClearanceWorld, clearance: float) -> FloatArray:
    """One greedy pass: from each kept point jump to the farthest later point in clear sight.

    The next point itself is always allowed (it is a piece of the input, certified before): so the
    result is never worse than the input and ends exactly at its end.
    """
    n = len(points)
    keep = [0]
    i = 0
    while i < n - 1:
        cand = np.arange(i + 2, n)
        j = i + 1
        if len(cand):
            ok = world.segment_is_clear(np.repeat(points[i : i + 1], len(cand), axis=0), points[cand],
                                        clearance, RESOLUTION)
            if np.any(ok):
                j = int(cand[np.flatnonzero(ok)[-1]])
        keep.append(j)
        i = j
    return points[keep]


def slide(poly: FloatArray, world: ClearanceWorld, clearance: float, rounds: int = 12) -> FloatArray:
    """Tighten the corners: each interior vertex moves towards the chord of its neighbours.

    Greedy pulling keeps its vertices on the input, so a corner wrapped around an obstacle stays on
    the input's wide detour; sliding moves it in until the two segments at it touch ``clearance``
    (the largest of a geometric series of steps at which both stay clear). Odd and even vertices
    alternate, so no two neighbours move at once; all candidates of a half-round are one batch.
    """
    p = poly.copy()
    fractions = np.array([1.0, 0.5, 0.25, 0.125, 0.0625])
    for _r in range(rounds):
        moved = False
        for parity in (1, 2):
            k = np.arange(parity, len(p) - 1, 2)
            if len(k) == 0:
                continue
            a, v, b = p[k - 1], p[k], p[k + 1]
            ab = b - a
            t = np.clip(np.einsum("ij,ij->i", v - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
            target = a + t[:, None] * ab
            cand = v[None] + fractions[:, None, None] * (target - v)[None]  # (F, K, 3)
            c = cand.reshape(-1, 3)
            aa = np.tile(a, (len(fractions), 1))
            bb = np.tile(b, (len(fractions), 1))
            ok = (world.segment_is_clear(aa, c, clearance, RESOLUTION)
                  & world.segment_is_clear(c, bb, clearance, RESOLUTION)).reshape(len(fractions), -1)
            step = np.linalg.norm(target - v, axis=1)
            for col in np.flatnonzero(ok.any(axis=0) & (step > 0.05)):
                p[k[col]] = cand[int(np.argmax(ok[:, col])), col]
                moved = True
        if not moved:
            break
    return dedupe(p)


def shortcut(raw: FloatArray, world: ClearanceWorld, clearance: float, step: float = 4.0,
             passes: int = 3) -> FloatArray:
    """The raw polyline string-pulled inside ``clearance`` (``passes`` rounds on ``step`` m samples).

    Segments of the input that do not keep ``clearance`` themselves (the raw path is only certified
    at the margin) are kept where no shortcut around them is clear, so the result is certified at
    min(clearance, the input's own clearance). It is never longer than the input.
    """
    poly = dedupe(np.asarray(raw, dtype=np.float64))
    for k in range(passes):
        dense = densify(poly, step)
        if k % 2:
            dense = dense[::-1]
        pulled = dedupe(pull(dense, world, clearance))
        if k % 2:
            pulled = pulled[::-1]
        pulled = slide(pulled, world, clearance)
        if length(pulled) >= length(poly) - 1e-6:
            break
        poly = pulled
    return poly
