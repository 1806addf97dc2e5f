"""Deconfliction: UAVs flying the same route from one depot get staggered until they keep the
separation at every instant (checked here on a finer grid than the planner's own check)."""

from __future__ import annotations

import numpy as np

from planner.model import Mission, Routes
from planner.paths.types import PairwisePaths
from planner.settings import SmoothingSettings
from planner.smoothing.deconflict import deconflict, separation
from planner.smoothing.stage import smooth_uav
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
