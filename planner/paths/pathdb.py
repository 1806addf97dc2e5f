"""The path database seam: where stage 1 keeps certified paths between runs (pure; no I/O here).

A stored path is keyed by the world (a fingerprint of bounds and obstacles), the geometry class
(margin, ceiling), the planner settings that shape paths and the pair's two endpoints, so a second
run over the same world reuses every path and a mission with more tasks plans only the new pairs.
Keys are unordered: the path is stored from the endpoint that sorts first, and reversed on use.
``gcs.pathdb`` is the on-disk (SQLite) implementation; ``MemoryPathStore`` keeps them in a dict.

A store may also keep stage 3's smoothed legs (``LegStore``): keyed by ``planner.smoothing.batch``'s
store keys (world, margin and everything the leg's shape depends on), so a warm run smooths only the
legs no run has smoothed before.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.smoothing.types import SmoothedLeg

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StoredPath:
    """A certified polyline from the key's first endpoint, or None and why the pair is forbidden.

    ``times[m]`` caches eq. 9 for motion class ``motions[m]`` (a UAV's limits, see
    ``planner.paths.matrix.motion_key``): (forward, backward) seconds along the stored orientation, so
    a warm run needs no motion-model evaluation either.
    """

    waypoints: FloatArray | None
    reason: str | None = None
    motions: tuple[str, ...] = ()
    times: FloatArray | None = None  # (len(motions), 2)

    def reversed(self) -> StoredPath:
        """The same entry seen from the other endpoint."""
        line = None if self.waypoints is None else self.waypoints[::-1]
        times = None if self.times is None else self.times[:, ::-1]
        return StoredPath(line, self.reason, self.motions, times)

    def with_times(self, motions: tuple[str, ...], times: FloatArray) -> StoredPath:
        """This entry with more cached times (``times`` (len(motions), 2) for the new motion classes)."""
        merged = times if self.times is None else np.vstack([self.times, times])
        return StoredPath(self.waypoints, self.reason, self.motions + motions, merged)


class PathStore(Protocol):
    """Read and write stored paths in batches (one round trip per build, not one per pair)."""

    def get_many(self, keys: Sequence[str]) -> dict[str, StoredPath]: ...

    def put_many(self, items: Mapping[str, StoredPath]) -> None: ...


@runtime_checkable
class LegStore(Protocol):
    """Read and write smoothed legs in batches: a path store that also keeps stage 3's work."""

    def get_legs(self, keys: Sequence[str]) -> dict[str, SmoothedLeg]: ...

    def put_legs(self, items: Mapping[str, SmoothedLeg]) -> None: ...


class MemoryPathStore:
    """A PathStore (and LegStore) in dicts: for tests and for reuse within one process."""

    def __init__(self) -> None:
        self.items: dict[str, StoredPath] = {}
        self.legs: dict[str, SmoothedLeg] = {}

    def get_many(self, keys: Sequence[str]) -> dict[str, StoredPath]:
        return {k: self.items[k] for k in keys if k in self.items}

    def put_many(self, items: Mapping[str, StoredPath]) -> None:
        self.items.update(items)

    def get_legs(self, keys: Sequence[str]) -> dict[str, SmoothedLeg]:
        return {k: self.legs[k] for k in keys if k in self.legs}

    def put_legs(self, items: Mapping[str, SmoothedLeg]) -> None:
        self.legs.update(items)


def _endpoint(p: FloatArray) -> tuple[float, float, float]:
    x, y, z = (round(float(v), 3) for v in p)  # millimetres: positions are given to 0.1 m or so
    return (x, y, z)


def pair_key(scope: str, a: FloatArray, b: FloatArray) -> tuple[str, bool]:
    """The store key of the pair (a, b) within ``scope`` (world, class, settings) and whether the stored
    path runs b -> a (so it must be reversed for a -> b)."""
    return pair_keys(scope, np.vstack([a, b]), np.array([0]), np.array([1]))[0]


def pair_keys(
    scope: str, points: FloatArray, first: NDArray[np.int64], second: NDArray[np.int64]
) -> list[tuple[str, bool]]:
    """``pair_key`` for many pairs of rows of ``points`` (each endpoint formatted once)."""
    ends = [_endpoint(p) for p in np.asarray(points, dtype=np.float64).reshape(-1, 3)]
    text = [repr(e) for e in ends]
    out: list[tuple[str, bool]] = []
    for i, j in zip(first.tolist(), second.tolist(), strict=True):
        flipped = ends[j] < ends[i]
        lo, hi = (text[j], text[i]) if flipped else (text[i], text[j])
        out.append((hashlib.sha256(f"{scope}|{lo}|{hi}".encode()).hexdigest()[:40], flipped))
    return out
