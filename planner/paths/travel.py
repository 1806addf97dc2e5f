"""Travel times stored once per kind: every UAV of a geometry class and motion profile shares one matrix.

Eq. 9's time on a certified path depends only on the path (the geometry class) and the UAV's motion
limits (``motion_key``), so a fleet of M UAVs in K kinds needs K matrices, not M. ``SharedTravelTimes``
holds the (K, N+1, N+1) float64 times (NaN marks a forbidden pair) and ``kind[u]``, the matrix of
UAV u. It reads like the contract's ``cost[u][p][q]`` (``None`` for forbidden) without ever
building the M x (N+1)^2 nested list of Python floats (at N = 960, M = 96 that list alone is ~3 GB).

float64, not float32: float32 keeps 7 digits, so a 2,000 s route summed from float32 legs differs
from the float64 sum by up to ~1e-4 s; the search compares F to 1e-9 and would take other branches,
and the paper-size results would no longer be identical. With K <= 4 kinds the memory is already
independent of M; the halving float32 would buy is not worth different plans.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, TypeVar, cast, overload

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.model import FleetInstance


T = TypeVar("T")


class _Indexed(Sequence[T]):
    """A sequence read by index (``_at``); a slice is a list of the items."""

    __slots__ = ()

    def _at(self, i: int) -> T:
        raise NotImplementedError

    @overload
    def __getitem__(self, i: int) -> T: ...
    @overload
    def __getitem__(self, i: slice) -> list[T]: ...
    def __getitem__(self, i: int | slice) -> T | list[T]:
        if isinstance(i, slice):
            return [self._at(j) for j in range(*i.indices(len(self)))]
        return self._at(i)


class _View(_Indexed[T]):
    """A read-only view of part of a shared matrix, equal to another view of equal values (NaN = NaN)."""

    __slots__ = ("_a",)

    def __init__(self, a: NDArray[np.float64]) -> None:
        self._a = a

    def __len__(self) -> int:
        return len(self._a)

    def __eq__(self, other: object) -> bool:
        if type(other) is type(self):
            return bool(np.array_equal(self._a, other._a, equal_nan=True))
        return isinstance(other, Sequence) and len(self) == len(other) and all(
            a == b for a, b in zip(self, other, strict=True)
        )

    __hash__ = None  # type: ignore[assignment]


class _Row(_View[float | None]):
    """One row c_u(p, .) of a shared matrix, read-only."""

    __slots__ = ()

    def _at(self, q: int) -> float | None:
        v = float(self._a[q])
        return None if v != v else v


class _Matrix(_View[_Row]):
    """One UAV's matrix c_u, a view of its kind's matrix."""

    __slots__ = ()

    def _at(self, p: int) -> _Row:
        return _Row(self._a[p])


class SharedTravelTimes(_Indexed[_Matrix]):
    """Per-UAV travel-time matrices (eq. 9) stored once per kind; ``times[kind[u]]`` is UAV u's."""

    __slots__ = ("kind", "times")

    def __init__(self, times: NDArray[np.float64], kind: NDArray[np.intp]) -> None:
        if times.ndim != 3 or times.shape[1] != times.shape[2]:
            raise ValueError(f"times: expected (kinds, N+1, N+1), got shape {times.shape}")
        if kind.ndim != 1 or (len(kind) and (kind.min() < 0 or kind.max() >= len(times))):
            raise ValueError("kind: one index into times per UAV")
        self.times = times
        self.kind = kind

    @classmethod
    def from_dense(cls, cost: NDArray[np.float64]) -> SharedTravelTimes:
        """Share the identical matrices of a dense (M, N+1, N+1) array (NaN forbidden)."""
        seen: dict[bytes, int] = {}
        kind = np.empty(len(cost), dtype=np.intp)
        keep: list[int] = []
        for u in range(len(cost)):
            key = np.ascontiguousarray(cost[u]).tobytes()
            if key not in seen:
                seen[key] = len(keep)
                keep.append(u)
            kind[u] = seen[key]
        return cls(np.ascontiguousarray(cost[keep]), kind)

    @property
    def n_kinds(self) -> int:
        return len(self.times)

    def __len__(self) -> int:
        return len(self.kind)

    def _at(self, u: int) -> _Matrix:
        return _Matrix(self.times[self.kind[u]])

    def __iter__(self) -> Iterator[_Matrix]:
        return (_Matrix(self.times[k]) for k in self.kind)

    def __eq__(self, other: object) -> bool:
        """Equal per UAV (NaN = NaN), whatever the kind numbering; a nested list compares by value."""
        if isinstance(other, SharedTravelTimes):
            return len(self) == len(other) and all(
                np.array_equal(self.times[a], other.times[b], equal_nan=True)
                for a, b in zip(self.kind.tolist(), other.kind.tolist(), strict=True)
            )
        return isinstance(other, Sequence) and self.to_nested() == list(other)

    __hash__ = None  # type: ignore[assignment]

    def matrix(self, u: int) -> NDArray[np.float64]:
        """UAV u's matrix as a read-only view (NaN forbidden)."""
        view: NDArray[np.float64] = self.times[int(self.kind[u])]
        view.flags.writeable = False
        return view

    def to_nested(self) -> list[list[list[float | None]]]:
        """The contract's nested list (for JSON output only: M x (N+1)^2 Python floats)."""
        per_kind: list[list[list[float | None]]] = []
        for k in range(self.n_kinds):
            rows: list[list[float | None]] = self.times[k].tolist()
            for p, q in np.argwhere(np.isnan(self.times[k])):
                rows[p][q] = None
            per_kind.append(rows)
        return [[list(r) for r in per_kind[k]] for k in self.kind]

    def with_legs(self, legs: dict[tuple[int, int, int], float]) -> SharedTravelTimes:
        """A copy where each flown leg (u, p, q) is at least ``seconds``: applied to u's kind.

        A directed leg is flown by one UAV at most, and its realised time is a property of the path
        and the motion profile, so the kind's matrix carries it for every UAV of that kind.
        """
        times = self.times.copy()
        for (u, p, q), seconds in legs.items():
            k = self.kind[u]
            old = times[k, p, q]
            times[k, p, q] = max(seconds, 0.0 if old != old else old)
        return SharedTravelTimes(times, self.kind.copy())


@dataclass(frozen=True)
class FleetProblem:
    """Stage 2's input, the typed value stage 1 returns: eq. 9 times per kind as numpy and the rest.

    ``times`` holds the (K, N+1, N+1) float64 matrices (NaN: forbidden, ``allowed`` is the mask) and
    the kind of each UAV; ``service`` (N+1,) with 0 at the depot, ``budget`` (M,), ``positions``
    (N+1, 3) when known. Immutable: a repair round makes a new one (``with_legs``). The contract's
    file form is ``FleetInstance`` (``gcs matrices`` / ``gcs route``); ``from_instance`` and
    ``to_instance`` are the one conversion between the two.
    """

    times: SharedTravelTimes
    service: NDArray[np.float64]
    budget: NDArray[np.float64]
    beta: float
    nodes: tuple[str, ...] | None = None
    uavs: tuple[str, ...] | None = None
    positions: NDArray[np.float64] | None = None
    reasons: Mapping[str, str] | None = None

    @property
    def n_tasks(self) -> int:
        return len(self.service) - 1

    @property
    def n_uavs(self) -> int:
        return len(self.times)

    @property
    def allowed(self) -> NDArray[np.bool_]:
        """(K, N+1, N+1): the transitions stage 1 found a certified path for."""
        mask: NDArray[np.bool_] = ~np.isnan(self.times.times)
        return mask

    def travel(self, u: int, p: int, q: int) -> float | None:
        """c_u(p, q) in seconds, None where forbidden."""
        v = float(self.times.times[self.times.kind[u], p, q])
        return None if v != v else v

    def with_legs(self, legs: dict[tuple[int, int, int], float]) -> FleetProblem:
        """The problem with every flown leg (u, p, q) at least its realised (smoothed) time."""
        return replace(self, times=self.times.with_legs(legs))

    @classmethod
    def from_instance(cls, instance: FleetInstance) -> FleetProblem:
        """The contract's instance as arrays (its identical matrices shared per kind; null -> NaN)."""
        cost = instance.cost
        times = cost if isinstance(cost, SharedTravelTimes) else SharedTravelTimes.from_dense(
            np.array(cost, dtype=np.float64)
        )
        return cls(
            times=times,
            service=np.asarray(instance.service_time, dtype=np.float64),
            budget=np.asarray(instance.budget, dtype=np.float64),
            beta=float(instance.beta),
            nodes=tuple(instance.nodes) if instance.nodes is not None else None,
            uavs=tuple(instance.uavs) if instance.uavs is not None else None,
            positions=np.asarray(instance.positions, dtype=np.float64) if instance.positions is not None else None,
            reasons=instance.reasons,
        )

    def to_instance(self) -> FleetInstance:
        """The contract's ``FleetInstance`` (for files); its ``cost`` reads as [M][N+1][N+1] but stays
        shared per kind (``SharedTravelTimes``; serialised in full only when written as JSON)."""
        from planner.model import FleetInstance

        # Built from checked parts (shapes by construction), so pydantic's per-float validation is skipped.
        return FleetInstance.model_construct(
            n_tasks=self.n_tasks,
            n_uavs=self.n_uavs,
            beta=self.beta,
            service_time=self.service.tolist(),
            budget=self.budget.tolist(),
            cost=cast("list[list[list[float | None]]]", self.times),
            nodes=list(self.nodes) if self.nodes is not None else None,
            uavs=list(self.uavs) if self.uavs is not None else None,
            positions=[tuple(p) for p in self.positions.tolist()] if self.positions is not None else None,
            reasons=dict(self.reasons) if self.reasons is not None else None,
        )
