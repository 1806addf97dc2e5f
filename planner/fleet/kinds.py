"""Per-UAV indexing of per-kind arrays: ``a[u, p, q]`` reads ``data[kind[u], p, q]`` without a copy.

Stage 2 addresses every matrix by UAV (``fa.arc[u]``, ``fa.arc[uavs, frm, to]``, ``fa.arc[:, 0, :]``).
UAVs of one kind (geometry class and motion profile) share one matrix, so the (M, N+1, N+1) arrays
are stored as (K, N+1, N+1) and the UAV index is mapped through ``kind`` on every read: ``a[u]`` is a
view, fancy reads gather only what they ask for.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


class PerUav:
    """A read-only (M, ...) array stored as (K, ...) data and an (M,) kind index."""

    __slots__ = ("data", "kind")

    def __init__(self, data: NDArray[Any], kind: NDArray[np.intp]) -> None:
        data.flags.writeable = False
        self.data = data
        self.kind = kind

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.kind), *self.data.shape[1:])

    @property
    def dtype(self) -> np.dtype[Any]:
        return self.data.dtype

    def __len__(self) -> int:
        return len(self.kind)

    def __getitem__(self, key: Any) -> Any:
        if isinstance(key, tuple):
            return self.data[(self.kind[key[0]], *key[1:])]
        return self.data[self.kind[key]]

    def kinds(self) -> list[list[int]]:
        """The UAVs of each kind, kind order."""
        out: list[list[int]] = [[] for _ in range(len(self.data))]
        for u, k in enumerate(self.kind.tolist()):
            out[k].append(u)
        return out

    def dense(self) -> NDArray[Any]:
        """The full (M, ...) array (a copy; for tests and small instances)."""
        return np.asarray(self.data[self.kind])
