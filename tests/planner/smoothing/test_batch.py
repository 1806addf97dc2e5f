"""Stage 3 fanned out: the plan of a parallel run is the serial run's, and cached legs are reused."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

import numpy as np
import pytest

from planner.model import Mission, Routes
from planner.parallel import ProcessPool
from planner.paths.pathdb import MemoryPathStore
from planner.paths.types import PairwisePaths
from planner.settings import SmoothingSettings
from planner.smoothing import batch, stage
from planner.smoothing.batch import LegCache, leg_key, smooth_all
from planner.smoothing.curve import Curve
from planner.smoothing.leg import leg_problem
from planner.smoothing.stage import SmoothingResult, smooth_routes
from planner.smoothing.stored import LEG_FORMAT, decode_leg, encode_leg
from planner.smoothing.types import SmoothedLeg
from planner.world.world import World
from tests.support.counting import counting_smoother

T = TypeVar("T")
R = TypeVar("R")


def _same_plan(a: SmoothingResult, b: SmoothingResult) -> None:
    assert len(a.uavs) == len(b.uavs)
    for x, y in zip(a.uavs, b.uavs, strict=True):
        assert x.route == y.route and x.over_budget == y.over_budget
        assert len(x.legs) == len(y.legs)
        for p, q in zip(x.legs, y.legs, strict=True):
            assert np.array_equal(p.curve.spline.t, q.curve.spline.t)
            assert np.array_equal(p.curve.control_points, q.curve.control_points)
            assert (p.fallback, p.repairs, p.tangents_kept) == (q.fallback, q.repairs, q.tangents_kept)
            # the reported clearance is a vectorised query's minimum: its last bits follow the batch
            assert p.min_clearance == pytest.approx(q.min_clearance, abs=1e-9)
        if x.timed is None or y.timed is None:
            assert x.timed is None and y.timed is None
            continue
        assert x.timed.delay == y.timed.delay and list(x.timed.holds) == list(y.timed.holds)
        assert x.timed.duration == y.timed.duration
    assert a.min_separation == b.min_separation and a.warnings == b.warnings


class _Recording:
    """A process pool that keeps what it was given (to show the legs really went to the workers)."""

    def __init__(self) -> None:
        self.chunks: list[batch._Chunk] = []
        self.scalings: list[list[stage._Scaling]] = []

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        work = list(items)
        self.chunks += [c for c in work if isinstance(c, batch._Chunk)]
        self.scalings += [c for c in work if isinstance(c, list)]
        return ProcessPool(2).map(fn, work)


def test_parallel_stage3_gives_the_serial_plan(mission: Mission, world: World, pairwise: PairwisePaths,
                                               routes: Routes, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = SmoothingSettings()
    serial = smooth_routes(mission, world, pairwise, routes, settings)
    monkeypatch.setattr(batch, "LEGS_PER_CHUNK", 1)  # one leg a chunk: no leg keeps its route's company
    monkeypatch.setattr(stage, "UAVS_PER_CHUNK", 1)  # and each UAV's time scaling a chunk of its own
    pool = _Recording()
    parallel = smooth_routes(mission, world, pairwise, routes, settings, executor=pool)
    assert [len(c.problems) for c in pool.chunks] == [1] * sum(len(r) - 1 for r in routes.routes if any(r))
    assert [len(c) for c in pool.scalings] == [1] * sum(1 for r in routes.routes if any(r))
    _same_plan(serial, parallel)


def test_cached_legs_are_reused_and_give_the_same_plan(mission: Mission, world: World, pairwise: PairwisePaths,
                                                      routes: Routes, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = SmoothingSettings()
    cache = LegCache()
    first = smooth_routes(mission, world, pairwise, routes, settings, cache=cache)
    n_legs = sum(len(r) - 1 for r in routes.routes if any(r))
    assert len(cache) == n_legs

    def refuse(chunk: batch._Chunk) -> list[SmoothedLeg]:
        raise AssertionError(f"{len(chunk.problems)} legs smoothed again")

    monkeypatch.setattr(batch, "_smooth_chunk", refuse)
    again = smooth_routes(mission, world, pairwise, routes, settings, cache=cache)
    _same_plan(first, again)


def test_leg_key_tells_apart_what_changes_the_shape(mission: Mission, world: World) -> None:
    raw = np.array([[0.0, 0.0, 30.0], [40.0, 5.0, 30.0], [80.0, 0.0, 35.0]])
    base = leg_problem(raw, world, 5.0, 120.0)
    s = SmoothingSettings()
    assert leg_key(base, s) == leg_key(leg_problem(raw.copy(), world, 5.0, 120.0), s)
    others = [
        leg_problem(raw + np.array([0.0, 0.0, 1e-6]), world, 5.0, 120.0),
        leg_problem(raw, world, 5.5, 120.0),
        leg_problem(raw, world, 5.0, 110.0),
        leg_problem(raw, world, 5.0, 120.0, max_curvature=0.2),
        leg_problem(raw, world, 5.0, 120.0, end_tangent=np.array([1.0, 0.0, 0.0])),
    ]
    assert len({leg_key(p, s) for p in [base, *others]}) == 1 + len(others)
    assert leg_key(base, s) != leg_key(base, s.model_copy(update={"clearance_weight": 1.0}))
    assert leg_key(base, s) == leg_key(base, s.model_copy(update={"sample_dt": 0.05}))


def test_a_cache_refuses_another_worlds_legs(mission: Mission, world: World, pairwise: PairwisePaths) -> None:
    raw = pairwise.paths[("c0", 0, 1)]
    cache = LegCache()
    smooth_all([leg_problem(raw, world, 5.0, 120.0)], SmoothingSettings(), cache=cache)
    other = World.from_mission(mission)
    with pytest.raises(ValueError, match="one world"):
        smooth_all([leg_problem(raw, other, 5.0, 120.0)], SmoothingSettings(), cache=cache)


def test_a_store_backed_cache_smooths_no_leg_of_an_earlier_run(mission: Mission, world: World,
                                                               pairwise: PairwisePaths, routes: Routes,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    settings, store = SmoothingSettings(), MemoryPathStore()
    calls = counting_smoother(monkeypatch)
    first = smooth_routes(mission, world, pairwise, routes, settings, cache=LegCache(store, "w|5.0"))
    n_legs = sum(len(r) - 1 for r in routes.routes if any(r))
    assert 0 < sum(calls) <= n_legs and len(store.legs) == sum(calls)
    smoothed = sum(calls)
    again = smooth_routes(mission, world, pairwise, routes, settings, cache=LegCache(store, "w|5.0"))
    assert sum(calls) == smoothed  # a new cache on the same store: every leg read back, none smoothed
    _same_plan(first, again)
    # another world's scope (fingerprint, margin) reads none of them
    smooth_routes(mission, world, pairwise, routes, settings, cache=LegCache(store, "w|6.0"))
    assert sum(calls) == 2 * smoothed


def test_stored_legs_decode_to_the_same_leg(world: World, pairwise: PairwisePaths) -> None:
    problems = [leg_problem(pairwise.paths[("c0", 0, q)], world, 5.0, 120.0) for q in (1, 2, 3)]
    for leg in smooth_all(problems, SmoothingSettings()):
        back = decode_leg(encode_leg(leg))
        assert back.curve.degree == leg.curve.degree
        assert np.array_equal(back.curve.spline.t, leg.curve.spline.t)
        assert np.array_equal(back.curve.control_points, leg.curve.control_points)
        assert np.array_equal(back.curve.corners, leg.curve.corners) and np.array_equal(back.raw, leg.raw)
        assert back.curve.length == leg.curve.length
        assert all(np.array_equal(a, b) for a, b in zip(back.curve.arc_table(), leg.curve.arc_table(), strict=True))
        assert Curve(leg.curve.spline, leg.curve.corners).arc_table()[1][-1] == back.curve.length  # as rebuilt
        assert dataclasses.replace(back, curve=leg.curve, raw=leg.raw) == leg  # every scalar, exactly
    blob = encode_leg(leg).replace(f'"format": {LEG_FORMAT}'.encode(), b'"format": 9')
    with pytest.raises(ValueError, match="format 9"):
        decode_leg(blob)
