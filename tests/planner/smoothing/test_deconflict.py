"""Deconfliction: UAVs flying the same route from one depot get staggered until they keep the
separation at every instant (checked here on a finer grid than the planner's own check)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.deconfliction import congested_depot
from planner.model import Mission, Routes
from planner.paths.types import PairwisePaths
from planner.settings import SmoothingSettings
from planner.smoothing import deconflict as deconflict_module
from planner.smoothing.deconflict import deconflict, separation
from planner.smoothing.stage import smooth_uav
from planner.smoothing.trajectory import TimedRoute
from planner.world.world import World


def test_identical_routes_are_staggered_to_the_minimum_separation(
    mission: Mission, world: World, pairwise: PairwisePaths, routes: Routes
) -> None:
    _, timed, _ = smooth_uav(mission, world, pairwise, 0, routes.routes[0], SmoothingSettings())
    assert timed is not None
    fleet = [timed, timed, timed, None]
    dec = deconflict(fleet, [15.0, 15.0, 15.0, 15.0], 15.0, 0.1)
    assert dec.delays[3] == 0.0
    assert len({round(d, 6) for d in dec.delays[:3]}) == 3  # all three leave at different times
    t = np.arange(0.0, max(d + timed.duration for d in dec.delays[:3]), 0.01)
    grid = np.full((len(t), 3, 3), np.nan)
    for j in range(3):
        shifted = timed.with_delay(dec.delays[j])
        on = shifted.airborne(t)
        grid[on, j] = shifted.state(t[on])[0]
    assert separation(grid) >= 15.0
    assert dec.guaranteed_separation >= 15.0
    assert dec.makespan_after > dec.makespan_before
    assert dec.makespan_increase > 0


def test_no_delay_when_routes_never_meet(mission: Mission, world: World, pairwise: PairwisePaths,
                                         routes: Routes) -> None:
    _, a, _ = smooth_uav(mission, world, pairwise, 0, routes.routes[0], SmoothingSettings())
    assert a is not None
    dec = deconflict([a], [15.0], 15.0, 0.1)
    assert dec.delays == [0.0] and dec.makespan_increase == 0.0


def _congested() -> list[TimedRoute | None]:
    """Eight UAVs with short routes (one or two 5 s tasks within 150 m) around one depot, open air:
    the layout (4) of bench.deconfliction's congested-depot table where holds win."""
    return congested_depot(8, 4)


def _fine_separation(fleet: list[TimedRoute]) -> float:
    t = np.arange(0.0, max(r.end for r in fleet), 0.02)
    grid = np.full((len(t), len(fleet), 3), np.nan)
    for j, r in enumerate(fleet):
        on = r.airborne(t)
        grid[on, j] = r.state(t[on])[0]
    return separation(grid)


def test_holds_cut_the_makespan_of_a_congested_depot_and_keep_the_separation() -> None:
    timed = _congested()
    speeds, endurance = [10.0] * len(timed), [2000.0] * len(timed)
    stagger = deconflict(timed, speeds, 15.0, 0.1, holds=False, orders=1)
    held = deconflict(timed, speeds, 15.0, 0.1, endurance=endurance, orders=1)  # longest first, + holds
    assert stagger.makespan_increase > 0.3  # the depot is congested: staggering alone is expensive
    assert held.makespan_after < 0.85 * stagger.makespan_after
    assert sum(map(sum, held.holds)) > 0
    best = deconflict(timed, speeds, 15.0, 0.1, endurance=endurance)  # + other placement orders
    assert best.makespan_after <= held.makespan_after
    for dec in (held, best):
        fleet = [dec.apply(u, r) for u, r in enumerate(timed) if r is not None]
        assert max(r.end for r in fleet) == pytest.approx(dec.makespan_after)
        assert _fine_separation(fleet) >= 15.0
        assert dec.guaranteed_separation >= 15.0
    for u, r in enumerate(timed):  # a hold is a hover at a node where the UAV is at rest
        assert r is not None
        for k, h in enumerate(held.holds[u]):
            assert h == 0.0 or r.profiles[k].v[-1] == 0.0


def test_no_holds_without_endurance_to_spare() -> None:
    timed = _congested()
    speeds = [10.0] * len(timed)
    dec = deconflict(timed, speeds, 15.0, 0.1, endurance=[r.duration for r in timed if r])
    assert sum(map(sum, dec.holds)) == 0.0
    assert dec.makespan_after <= deconflict(timed, speeds, 15.0, 0.1, holds=False, orders=1).makespan_after


def _brute_first(grid: np.ndarray, n: int, others: list[int], own: np.ndarray, radius: np.ndarray,
                 start: int = 0) -> int | None:
    """First sample i >= start where own comes within radius of a placed UAV: every distance, no screen."""
    rows = grid[n + start : n + len(own), others]  # (T, P, 3), NaN where absent
    d2 = np.sum((rows - own[start:, None, :]) ** 2, axis=2)
    hit = np.any(np.where(np.isnan(d2), np.inf, d2) < radius[None, :] ** 2, axis=1)
    return start + int(np.argmax(hit)) if hit.any() else None


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), screen=st.sampled_from([1, 2, 16]))
def test_placement_checks_find_what_checking_every_sample_finds(seed: int, screen: int) -> None:
    rng = np.random.default_rng(seed)
    m = 5
    air = deconflict_module._Airspace(4000, m)
    for u in range(m - 1):  # random walks from a shared depot, placed at random departures
        walk = np.cumsum(rng.normal(0.0, 1.5, size=(int(rng.integers(50, 900)), 3)), axis=0)
        air.put(u, int(rng.integers(0, 300)), walk)
    own = np.cumsum(rng.normal(0.0, 1.5, size=(int(rng.integers(30, 700)), 3)), axis=0)
    others, radius = list(range(m - 1)), np.full(m - 1, float(rng.uniform(1.0, 12.0)))
    start = int(rng.integers(0, len(own)))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(deconflict_module, "SCREEN", screen)
        for n in (0, 37, 250):
            assert air.first_conflict(n, others, own, radius, start) == _brute_first(air.grid, n, others, own, radius,
                                                                                     start)
        got = air.earliest(0, others, own, radius, 5)
    want = next(c for c in range(0, 10**6, 5) if _brute_first(air.grid, c, others, own, radius) is None)
    assert got == want
