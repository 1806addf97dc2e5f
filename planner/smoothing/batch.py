"""Every leg of a plan smoothed once: looked up in a ``LegCache``, the rest fanned out in chunks.

A leg's smoothed shape depends only on its ``LegProblem`` (raw polyline, margin, ceiling, curvature
limit, end tangents, region) and the method and its settings: certification does not depend on
which other legs share its batch (``planner.smoothing.repair.check_many``). So a leg can be smoothed
in any process and in any company and give the same shape, which makes both the cache and the
parallel map exact: the pipeline's repair rounds reuse every leg they flew before, and a chunked
run on a process pool or a Dask cluster gives the plan the serial run gives. A cache backed by a
``LegStore`` (the pipeline passes the plan's path store) reads what earlier runs smoothed and keeps
what this one smooths, so a warm run over the same world smooths only new legs.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from planner.parallel import Executor, SerialExecutor
from planner.paths.pathdb import LegStore
from planner.progress import Progress, no_progress
from planner.settings import SmoothingSettings
from planner.smoothing.leg import smooth_legs
from planner.smoothing.stored import LEG_FORMAT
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
    With a ``store`` it also reads and writes the legs there under ``store_key`` (``scope`` names
    the world: its fingerprint and margin, as stage 1's path keys do), in one batch per plan round.
    """

    def __init__(self, store: LegStore | None = None, scope: str = "") -> None:
        self._legs: dict[bytes, SmoothedLeg] = {}
        self._world: ClearanceWorld | None = None
        self.store = store
        self.scope = scope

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

    def store_key(self, key: bytes) -> str:
        """The key of a leg in the store: its ``leg_key`` within this cache's world and the leg format."""
        return hashlib.sha256(f"leg{LEG_FORMAT}|{self.scope}|{key.hex()}".encode()).hexdigest()[:40]

    def load(self, keys: Iterable[bytes]) -> int:
        """Read the legs of ``keys`` this cache lacks from the store (one batch); how many it found."""
        if self.store is None:
            return 0
        wanted = {self.store_key(k): k for k in keys if k not in self._legs}
        found = self.store.get_legs(list(wanted)) if wanted else {}
        for name, leg in found.items():
            self._legs[wanted[name]] = leg
        return len(found)

    def save(self, keys: Iterable[bytes]) -> None:
        """Write the legs of ``keys`` (held by this cache) to the store, one batch."""
        if self.store is not None:
            items = {self.store_key(k): self._legs[k] for k in keys}
            if items:
                self.store.put_legs(items)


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
    the rest in chunks of ``LEGS_PER_CHUNK`` on ``executor`` (in this process when ``None``); a cache
    with a store reads the legs it lacks from there first and writes the new ones back."""
    cache = cache if cache is not None else LegCache()
    keys = [leg_key(p, settings) for p in problems]
    cache.load(keys)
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
    cache.save(order)
    out: list[SmoothedLeg] = []
    for k, p in zip(keys, problems, strict=True):
        got = cache.get(k, p)
        assert got is not None  # every key was stored above
        out.append(got)
    return out
