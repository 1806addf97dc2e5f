"""Every leg of a plan smoothed once: looked up in a ``LegCache``, the rest fanned out in chunks.

A leg's smoothed shape depends only on its ``LegProblem`` (raw polyline, margin, ceiling, curvature
limit, end tangents, region) and the method and its settings: certification does not depend on
which other legs share its batch (``planner.smoothing.repair.check_many``). So a leg can be smoothed
in any process and in any company and give the same shape, which makes both the cache and the
parallel map exact: the pipeline's repair rounds reuse every leg they flew before, and a chunked
run on a process pool or a Dask cluster gives the plan the serial run gives.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.parallel import Executor, SerialExecutor
from planner.progress import Progress, no_progress
from planner.settings import SmoothingSettings
from planner.smoothing.leg import smooth_legs
from planner.smoothing.types import LegProblem, SmoothedLeg
from planner.world.protocol import ClearanceWorld

LEGS_PER_CHUNK = 24  # legs per unit of parallel work: a few dozen chunks at 1,000 legs
TIMING_FIELDS = {"sample_dt", "min_separation"}  # settings of time scaling and deconfliction, not of shapes


def leg_key(problem: LegProblem, settings: SmoothingSettings) -> bytes:
    """What a leg's shape depends on (its problem less the world, and every smoothing
    setting but those of time scaling and deconfliction)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(problem.raw, dtype=np.float64).tobytes())
    scalars = [problem.margin, np.nan if problem.ceiling is None else problem.ceiling, problem.max_curvature]
    h.update(np.asarray(scalars, dtype=np.float64).tobytes())
    for v in (problem.start_tangent, problem.end_tangent, *(problem.bounds or (None, None))):
        h.update(b"-" if v is None else np.asarray(v, dtype=np.float64).tobytes())
    h.update(settings.model_dump_json(exclude=TIMING_FIELDS).encode())
    return h.digest()


class LegCache:
    """Smoothed legs of one world by ``leg_key``: a plan's repair rounds smooth each leg once.

    A cache belongs to the world of the first leg it stores (a leg of another world is refused).
    """

    def __init__(self) -> None:
        self._legs: dict[bytes, SmoothedLeg] = {}
        self._world: ClearanceWorld | None = None

    def __len__(self) -> int:
        return len(self._legs)

    def _same_world(self, problem: LegProblem) -> None:
        if self._world is None:
            self._world = problem.world
        elif problem.world is not self._world:
            raise ValueError("LegCache: a cache holds the legs of one world; use a new cache for another")

    def get(self, key: bytes, problem: LegProblem) -> SmoothedLeg | None:
        self._same_world(problem)
        return self._legs.get(key)

    def put(self, key: bytes, problem: LegProblem, leg: SmoothedLeg) -> None:
        self._same_world(problem)
        self._legs[key] = leg


@dataclass(frozen=True)
class _Chunk:
    """A unit of parallel work: some legs of one world with the method's settings."""

    settings: SmoothingSettings
    problems: tuple[LegProblem, ...]


def _smooth_chunk(chunk: _Chunk) -> list[SmoothedLeg]:
    """Top-level (picklable) worker: the chunk's legs, certified in one batch."""
    return smooth_legs(chunk.problems, chunk.settings.method, chunk.settings)


def smooth_all(
    problems: Sequence[LegProblem],
    settings: SmoothingSettings,
    executor: Executor | None = None,
    cache: LegCache | None = None,
    progress: Progress = no_progress,
) -> list[SmoothedLeg]:
    """The smoothed leg of every problem (input order): cached legs reused, equal legs smoothed once,
    the rest in chunks of ``LEGS_PER_CHUNK`` on ``executor`` (in this process when ``None``)."""
    cache = cache if cache is not None else LegCache()
    keys = [leg_key(p, settings) for p in problems]
    todo: dict[bytes, LegProblem] = {}
    for k, p in zip(keys, problems, strict=True):
        if cache.get(k, p) is None and k not in todo:
            todo[k] = p
    order = list(todo)
    chunks = [_Chunk(settings, tuple(todo[k] for k in order[c : c + LEGS_PER_CHUNK]))
              for c in range(0, len(order), LEGS_PER_CHUNK)]
    runner = executor if executor is not None and len(chunks) > 1 else SerialExecutor()
    done = len(problems) - len(order)
    progress("stage3", done, len(problems))
    at = 0
    for legs in runner.map(_smooth_chunk, chunks):
        for leg in legs:
            cache.put(order[at], todo[order[at]], leg)
            at += 1
        done += len(legs)
        progress("stage3", done, len(problems))
    out: list[SmoothedLeg] = []
    for k, p in zip(keys, problems, strict=True):
        got = cache.get(k, p)
        assert got is not None  # every key was stored above
        out.append(got)
    return out
