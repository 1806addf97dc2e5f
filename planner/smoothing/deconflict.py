"""Fleet deconfliction (beyond the paper): a minimum separation between airborne UAVs at all times.

All UAVs share one depot. Departures are staggered: UAVs are placed longest route first (so the
makespan-setting routes leave at once and the delays fall on routes with slack), each with the
smallest departure delay, a multiple of ``step``, at which its whole flight keeps the separation
from every UAV already placed. A delay shifts the arrival too, so arrivals are staggered as well.
UAVs on the ground at the depot (before take-off, after landing) are exempt.

Where staggering alone costs makespan (a congested depot: take-offs queue behind landings, routes
cross), a second plan is made with **holds**: a UAV that would have to leave later departs as
early as the depot allows and hovers longer at a node where it is at rest anyway (a task it has
served, a stop) just before the conflict, so only the rest of its flight shifts. The plan with the
smaller makespan is kept; holds count against the UAV's endurance and are never planned past it.

The check runs on samples every ``dt`` (numpy over time, all placed UAVs at once). Between two
samples two UAVs close in by at most (v_i + v_j) dt / 2 from the nearer sample, so samples are
required to keep ``min_sep + (v_i + v_j) dt / 2``: that guarantees ``min_sep`` at every instant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.smoothing.trajectory import TimedRoute

FloatArray = NDArray[np.float64]

CHUNK = 512  # time steps per vectorised block of the dense all-pairs check
BLOCK = 64  # samples per bounding-box block of the placement checks
SCREEN = 16  # blocks whose boxes a full check compares at once
CANDIDATES = 32  # departure delays screened together on their take-off and landing samples ...
TAIL = 128  # ... the first BLOCK and the last TAIL samples of the flight
ORDERS = 8  # placement orders tried when staggering costs makespan (longest first + seeded shuffles) ...
ORDER_BUDGET = 64  # ... at most this many UAV placements per plan kind, so big fleets try fewer


@dataclass(frozen=True)
class Deconfliction:
    """Departure delays and hover holds (seconds) per UAV, and what they achieved and cost.

    ``holds[u][k]`` is the extra hover at the end of leg k of UAV u (at a node where it is at rest),
    on top of the service time; all zero for a UAV that is only staggered, empty for an idle one.
    """

    delays: list[float]
    min_separation: float  # closest sampled approach of two airborne UAVs (inf: never two airborne)
    guaranteed_separation: float  # lower bound at every instant
    makespan_before: float
    makespan_after: float
    holds: list[list[float]] = field(default_factory=list)

    @property
    def makespan_increase(self) -> float:
        return (self.makespan_after - self.makespan_before) / self.makespan_before if self.makespan_before else 0.0

    def apply(self, u: int, route: TimedRoute) -> TimedRoute:
        """UAV u's timed route with its departure delay and holds."""
        extra = self.holds[u] if u < len(self.holds) and self.holds[u] else [0.0] * len(route.holds)
        return TimedRoute(route.profiles, [h + e for h, e in zip(route.holds, extra, strict=True)], self.delays[u])


def _samples(route: TimedRoute, dt: float) -> FloatArray:
    """Positions every dt from take-off up to and including the first sample at or after landing."""
    n = math.ceil(route.duration / dt - 1e-9) + 1
    pos, _, _ = route.with_delay(0.0).state(np.arange(n, dtype=np.float64) * dt)
    return pos


class _Airspace:
    """The (T, M, 3) samples of the placed flights (NaN: absent) and their bounding boxes per block of
    ``BLOCK`` samples: a query gathers only the UAVs whose box in that block comes within reach, so
    a check costs about T x (UAVs nearby), not T x M (the O(M^2 T) of a dense all-pairs check)."""

    def __init__(self, length: int, m: int) -> None:
        self.m = m
        self.grid = np.full((0, m, 3), np.nan)
        self.lo = np.full((0, m, 3), np.inf)
        self.hi = np.full((0, m, 3), -np.inf)
        self.ensure(length)

    def ensure(self, length: int) -> None:
        """Room for samples up to ``length`` (grown geometrically, in whole blocks)."""
        if length <= len(self.grid):
            return
        blocks = max(math.ceil(length / BLOCK), 2 * len(self.lo))
        more = blocks - len(self.lo)
        self.grid = np.concatenate([self.grid, np.full((more * BLOCK, self.m, 3), np.nan)])
        self.lo = np.concatenate([self.lo, np.full((more, self.m, 3), np.inf)])
        self.hi = np.concatenate([self.hi, np.full((more, self.m, 3), -np.inf)])

    def put(self, u: int, n: int, own: FloatArray) -> None:
        """Place UAV u's samples from sample n on (replacing whatever it had)."""
        self.ensure(n + len(own))
        self.grid[:, u] = np.nan
        self.lo[:, u], self.hi[:, u] = np.inf, -np.inf
        self.grid[n : n + len(own), u] = own
        b0, b1 = n // BLOCK, (n + len(own) - 1) // BLOCK + 1
        seg = self.grid[b0 * BLOCK : b1 * BLOCK, u].reshape(b1 - b0, BLOCK, 3)
        lo, hi = np.fmin.reduce(seg, axis=1), np.fmax.reduce(seg, axis=1)
        self.lo[b0:b1, u] = np.where(np.isnan(lo), np.inf, lo)
        self.hi[b0:b1, u] = np.where(np.isnan(hi), -np.inf, hi)

    def first_conflict(self, n: int, others: list[int], own: FloatArray, radius: FloatArray,
                       start: int = 0) -> int | None:
        """First i >= start where own[i] comes within radius (P,) of UAV others[j] at sample n + i.

        Block by block with early exit (most candidate delays fail in the first block, near the
        depot); the block boxes are compared ``SCREEN`` blocks at a time, and squared distances
        taken only in blocks where some UAV's box is within reach, and of those UAVs only.
        """
        self.ensure(n + len(own))
        cols = np.asarray(others, dtype=np.intp)
        reach = radius[:, None]
        b_first, b_last = (n + start) // BLOCK, (n + len(own) - 1) // BLOCK
        for c0 in range(b_first, b_last + 1, SCREEN):
            blocks = np.arange(c0, min(c0 + SCREEN, b_last + 1))
            edges = np.maximum(blocks * BLOCK - n, start)  # own index where each block starts
            if edges[0] >= len(own):
                break
            part = own[: min(len(own), int(blocks[-1] + 1) * BLOCK - n)]
            seg_lo = np.minimum.reduceat(part, edges, axis=0)[:, None]  # (B, 1, 3): own's box per block
            seg_hi = np.maximum.reduceat(part, edges, axis=0)[:, None]
            lo, hi = self.lo[c0 : blocks[-1] + 1][:, cols], self.hi[c0 : blocks[-1] + 1][:, cols]  # (B, P, 3)
            near = np.all((lo - reach <= seg_hi) & (hi + reach >= seg_lo), axis=2)
            for k in np.flatnonzero(near.any(axis=1)).tolist():
                i = int(edges[k])
                j = min(len(own), int(blocks[k] + 1) * BLOCK - n)
                seg, nk = own[i:j], near[k]
                diff = self.grid[n + i : n + j][:, cols[nk]] - seg[:, None, :]
                hit = np.any(np.einsum("tpk,tpk->tp", diff, diff) < radius[nk][None, :] ** 2, axis=1)
                if np.any(hit):
                    return i + int(np.argmax(hit))
        return None

    def earliest(self, n: int, others: list[int], own: FloatArray, radius: FloatArray, step: int) -> int:
        """The first departure n + k step (k >= 0) at which ``own`` keeps ``radius`` from ``others``.

        The answer of trying the delays one by one with ``first_conflict``, found faster: at a shared
        depot nearly every conflict is at take-off or landing, so the delays are screened
        ``CANDIDATES`` at a time on their first ``BLOCK`` samples, those left on their last ``TAIL``
        (a sampled conflict anywhere rules a delay out, so the screen is exact), and only a delay
        that passes both is checked in full.
        """
        cols = np.asarray(others, dtype=np.intp)
        windows = [(0, min(BLOCK, len(own))), (max(len(own) - TAIL, 0), len(own))]  # take-off, landing
        while True:
            cands = n + step * np.arange(CANDIDATES)
            self.ensure(int(cands[-1]) + len(own))
            alive = np.ones(len(cands), dtype=bool)
            for a, b in windows:
                if alive.any():
                    alive[alive] = ~self._window_hits(cands[alive], a, own[a:b], cols, radius)
            for c in cands[alive]:
                if self.first_conflict(int(c), others, own, radius) is None:
                    return int(c)
            n = int(cands[-1]) + step

    def _window_hits(self, cands: NDArray[np.int64], a: int, part: FloatArray, cols: NDArray[np.intp],
                     radius: FloatArray) -> NDArray[np.bool_]:
        """Per departure ``cands[k]``, whether samples a.. of the flight (``part``) come within ``radius``
        of a placed UAV ``cols`` at those times (UAVs whose boxes stay out of reach are skipped)."""
        lo, hi = part.min(axis=0), part.max(axis=0)
        b0, b1 = (int(cands[0]) + a) // BLOCK, (int(cands[-1]) + a + len(part) - 1) // BLOCK + 1
        reach = radius[:, None]
        near = np.all((self.lo[b0:b1, cols].min(axis=0) - reach <= hi)
                      & (self.hi[b0:b1, cols].max(axis=0) + reach >= lo), axis=1)
        if not np.any(near):
            return np.zeros(len(cands), dtype=bool)
        first = int(cands[0]) + a
        rows = self.grid[first : int(cands[-1]) + a + len(part), cols[near]]  # (R, P, 3)
        view = np.lib.stride_tricks.sliding_window_view(rows, len(part), axis=0)[cands - cands[0]]  # (K, P, 3, W)
        diff = view - part.T[None, None]
        close = np.einsum("kpcw,kpcw->kpw", diff, diff) < radius[near][None, :, None] ** 2
        hits: NDArray[np.bool_] = np.any(close, axis=(1, 2))
        return hits

    def closest(self, speed: FloatArray, dt: float) -> tuple[float, float]:
        """Closest sampled approach of two present UAVs, and the least of distance - (v_i + v_j) dt / 2
        over pairs (the separation guaranteed at every instant). A pair's block is measured only if
        its boxes' gap could still beat the best found so far."""
        iu, ju = np.triu_indices(self.m, 1)
        guard = (speed[iu] + speed[ju]) * dt / 2.0
        sampled = guaranteed = math.inf
        for b in range(len(self.lo)):
            lo, hi = self.lo[b], self.hi[b]
            gap = np.maximum(np.maximum(lo[ju] - hi[iu], lo[iu] - hi[ju]), 0.0)
            lower = np.sqrt(np.einsum("pk,pk->p", gap, gap))  # inf where either is absent
            cand = np.flatnonzero((lower < sampled) | (lower - guard < guaranteed))
            if len(cand) == 0:
                continue
            g = self.grid[b * BLOCK : (b + 1) * BLOCK]
            d = np.linalg.norm(g[:, iu[cand]] - g[:, ju[cand]], axis=2)
            d = np.where(np.isnan(d), np.inf, d).min(axis=0)
            sampled = min(sampled, float(d.min()))
            guaranteed = min(guaranteed, float((d - guard[cand]).min()))
        return sampled, guaranteed


def _rests(route: TimedRoute) -> list[tuple[int, float, FloatArray]]:
    """(leg k, departure time from take-off, node) of every node before landing where the UAV is at rest."""
    starts = route.starts
    out = []
    for k in range(len(route.profiles) - 1):
        prof = route.profiles[k]
        if prof.v[-1] <= 1e-9:
            out.append((k, float(starts[k + 1]), prof.curve.end))
    return out


def _with_holds(air: _Airspace, others: list[int], route: TimedRoute, own: FloatArray, radius: FloatArray,
                step_n: int, dt: float, limit: int, budget: float) -> tuple[int, list[int], FloatArray] | None:
    """Departure index, hold steps per leg and samples of the earliest-finishing schedule with holds.

    Greedy on the first conflict: the UAV holds one more step at its latest rest before the conflict
    (a task it has just served, or a stop), or leaves one step later if there is none. Only the part
    after the hold is checked again. None if it does not finish before sample ``limit`` (the
    departure-only schedule) or the holds would exceed the endurance ``budget``.
    """
    rests = _rests(route)
    steps = [0] * len(route.profiles)
    n, scan = 0, 0
    while n + len(own) < limit and route.duration + sum(steps) * dt <= budget:
        c = air.first_conflict(n, others, own, radius, scan)
        if c is None:
            return n, steps, own
        best: tuple[int, int, FloatArray] | None = None
        shift = 0
        for k, t_dep, node in rests:
            shift += steps[k]
            j = math.floor((t_dep / dt) + shift + 1e-9) + 1  # first sample after leaving the node
            if j <= c:
                best = (k, j, node)
        if best is None:
            n, scan = n + step_n, 0
            continue
        k, j, node = best
        own = np.concatenate([own[:j], np.repeat(node[None, :], step_n, axis=0), own[j:]])
        steps[k] += step_n
        scan = max(j - 1, 0)
    return None


def deconflict(
    routes: Sequence[TimedRoute | None],
    max_speeds: Sequence[float],
    min_sep: float,
    dt: float,
    step: float = 0.5,
    endurance: Sequence[float] | None = None,
    holds: bool = True,
    orders: int = ORDERS,
) -> Deconfliction:
    """Staggered departures, and holds where they land the fleet earlier, keeping ``min_sep`` (module doc).

    Staggering alone, longest route first, is planned first; only if it costs makespan are more
    plans made: with holds (``holds``), and both kinds in up to ``orders`` - 1 other placement
    orders (seeded shuffles; the greedy is order-sensitive), and the one with the smallest makespan
    is kept (the first on a tie, so staggering longest first wins ties: it costs no endurance).
    """
    plan = _Plan(routes, max_speeds, min_sep, dt, step, endurance)
    stagger = plan.result(*plan.greedy(False, plan.order))
    if not (holds or orders > 1) or stagger.makespan_after <= stagger.makespan_before + 1e-9:
        return stagger
    best = stagger
    rng = np.random.default_rng(0)  # fixed: the plan is deterministic
    tried = [plan.order] + [[plan.order[i] for i in rng.permutation(len(plan.order))]
                             for _ in range(max(0, min(orders, ORDER_BUDGET // max(len(plan.order), 1)) - 1))]
    kinds = (False, True) if holds else (False,)
    for k, order in enumerate(tried):
        for with_holds in kinds if k else kinds[1:]:
            result = plan.result(*plan.greedy(with_holds, order))
            if result.makespan_after < best.makespan_after - 1e-9:
                best = result
    return best


class _Plan:
    """The sampled flights of one deconfliction and the placements tried on them."""

    def __init__(self, routes: Sequence[TimedRoute | None], max_speeds: Sequence[float], min_sep: float,
                 dt: float, step: float, endurance: Sequence[float] | None) -> None:
        self.routes, self.dt, self.min_sep = routes, dt, min_sep
        self.m = len(routes)
        self.step_n = max(1, round(step / dt))
        self.samples = {u: _samples(r, dt) for u, r in enumerate(routes) if r is not None}
        self.before = max((r.duration for r in routes if r is not None), default=0.0)
        self.order = sorted(self.samples, key=lambda u: -len(self.samples[u]))  # longest route first
        self.speed = np.asarray(max_speeds, dtype=np.float64)
        self.budget = [math.inf if endurance is None else float(endurance[u]) for u in range(self.m)]

    def _radius(self, u: int, others: list[int]) -> FloatArray:
        out: FloatArray = self.min_sep + (self.speed[u] + self.speed[others]) * self.dt / 2.0
        return out

    def greedy(self, holds: bool, order: list[int]) -> tuple[list[int], list[list[int]], _Airspace]:
        """UAVs in ``order``, each at its smallest departure delay; with ``holds``, a UAV whose delay
        would cost makespan holds at its rests instead wherever that lands it earlier."""
        air = _Airspace(max((len(p) for p in self.samples.values()), default=0) * 2 + 1, self.m)
        placed: list[int] = []
        start = [0] * self.m
        steps: list[list[int]] = [[] if r is None else [0] * len(r.profiles) for r in self.routes]
        makespan_n = max((len(p) for p in self.samples.values()), default=0)
        for u in order:
            own = self.samples[u]
            route = self.routes[u]
            assert route is not None
            radius = self._radius(u, placed)
            n = air.earliest(0, placed, own, radius, self.step_n) if placed else 0
            if holds and placed and n + len(own) > makespan_n:  # staggering alone would cost makespan
                held = _with_holds(air, placed, route, own, radius, self.step_n, self.dt, n + len(own),
                                   self.budget[u])
                if held is not None:
                    n, steps[u], own = held
            air.put(u, n, own)
            start[u] = n
            placed.append(u)
            makespan_n = max(makespan_n, n + len(own))
        return start, steps, air

    def result(self, start: list[int], steps: list[list[int]], air: _Airspace) -> Deconfliction:
        """The plan's delays, holds, separation reached and guaranteed, and makespan."""
        dt, m, speed = self.dt, self.m, self.speed
        delays = [start[u] * dt if self.routes[u] is not None else 0.0 for u in range(m)]
        extra = [[s * dt for s in steps[u]] for u in range(m)]
        after = max((delays[u] + r.duration + sum(extra[u]) for u, r in enumerate(self.routes) if r is not None),
                    default=0.0)
        sampled, guaranteed = air.closest(speed, dt)
        return Deconfliction(delays, sampled, guaranteed, self.before, after, extra)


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
