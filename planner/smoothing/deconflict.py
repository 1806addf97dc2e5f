"""Fleet deconfliction (beyond the paper): a minimum separation between airborne UAVs at all times.

All UAVs share one depot. Departures are staggered: UAVs are placed longest route first (so the
makespan-setting routes leave at once and the delays fall on routes with slack), each with the
smallest departure delay, a multiple of ``step``, at which its whole flight keeps the separation
from every UAV already placed. A delay shifts the arrival too, so arrivals are staggered as well.
UAVs on the ground at the depot (before take-off, after landing) are exempt.

The check runs on samples every ``dt`` (numpy over time, all placed UAVs at once). Between two
samples two UAVs close in by at most (v_i + v_j) dt / 2 from the nearer sample, so samples are
required to keep ``min_sep + (v_i + v_j) dt / 2``: that guarantees ``min_sep`` at every instant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.smoothing.trajectory import TimedRoute

FloatArray = NDArray[np.float64]

CHUNK = 512  # time steps per vectorised block


@dataclass(frozen=True)
class Deconfliction:
    """Departure delays (seconds, per UAV; 0 for idle ones) and what they achieved and cost."""

    delays: list[float]
    min_separation: float  # closest sampled approach of two airborne UAVs (inf: never two airborne)
    guaranteed_separation: float  # lower bound at every instant
    makespan_before: float
    makespan_after: float

    @property
    def makespan_increase(self) -> float:
        return (self.makespan_after - self.makespan_before) / self.makespan_before if self.makespan_before else 0.0


def _samples(route: TimedRoute, dt: float) -> FloatArray:
    """Positions every dt from take-off up to and including the first sample at or after landing."""
    n = math.ceil(route.duration / dt - 1e-9) + 1
    pos, _, _ = route.with_delay(0.0).state(np.arange(n, dtype=np.float64) * dt)
    return pos


def _conflict(window: FloatArray, own: FloatArray, radius: FloatArray) -> bool:
    """Whether own (K, 3) comes within radius (P,) of any placed UAV in window (K, P, 3) (NaN: absent)."""
    for a in range(0, len(own), CHUNK):
        d = np.linalg.norm(window[a : a + CHUNK] - own[a : a + CHUNK, None, :], axis=2)
        if np.any(d < radius[None, :]):
            return True
    return False


def deconflict(
    routes: Sequence[TimedRoute | None],
    max_speeds: Sequence[float],
    min_sep: float,
    dt: float,
    step: float = 0.5,
) -> Deconfliction:
    """Staggered departure delays that keep ``min_sep`` between airborne UAVs (see module doc)."""
    m = len(routes)
    step_n = max(1, round(step / dt))
    samples = {u: _samples(r, dt) for u, r in enumerate(routes) if r is not None}
    before = max((r.duration for r in routes if r is not None), default=0.0)
    order = sorted(samples, key=lambda u: -len(samples[u]))
    horizon = max((len(p) for p in samples.values()), default=0) * 2 + 1
    grid = np.full((horizon, m, 3), np.nan)
    placed: list[int] = []
    start = [0] * m
    speed = np.asarray(max_speeds, dtype=np.float64)
    for u in order:
        own = samples[u]
        radius = min_sep + (speed[u] + speed[placed]) * dt / 2.0 if placed else np.zeros(0)
        n = 0
        while placed:
            if n + len(own) > len(grid):
                grid = np.concatenate([grid, np.full((len(grid), m, 3), np.nan)])
            if not _conflict(grid[n : n + len(own)][:, placed], own, radius):
                break
            n += step_n
        if n + len(own) > len(grid):
            grid = np.concatenate([grid, np.full((n + len(own), m, 3), np.nan)])
        grid[n : n + len(own), u] = own
        start[u] = n
        placed.append(u)
    delays = [start[u] * dt if routes[u] is not None else 0.0 for u in range(m)]
    after = max((delays[u] + r.duration for u, r in enumerate(routes) if r is not None), default=0.0)
    pair = pair_separation(grid)
    sampled = float(pair.min()) if pair.size else math.inf
    iu, ju = np.triu_indices(m, 1)
    slack = pair - (speed[iu] + speed[ju]) * dt / 2.0  # what each pair keeps at every instant
    guaranteed = float(slack.min()) if slack.size else math.inf
    return Deconfliction(delays, sampled, guaranteed, before, after)


def pair_separation(grid: FloatArray) -> FloatArray:
    """Per pair (i < j, triu order) the closest distance while both are present (inf: never)."""
    m = grid.shape[1]
    iu, ju = np.triu_indices(m, 1)
    best = np.full(len(iu), np.inf)
    for a in range(0, len(grid), CHUNK):
        g = grid[a : a + CHUNK]
        d = np.linalg.norm(g[:, iu] - g[:, ju], axis=2)
        d = np.where(np.isnan(d), np.inf, d)
        best = np.minimum(best, d.min(axis=0)) if len(d) else best
    return best


def separation(grid: FloatArray) -> float:
    """Closest distance between two present (non-NaN) UAVs over a (T, M, 3) sample grid."""
    pair = pair_separation(grid)
    return float(pair.min()) if pair.size else math.inf
