"""``ClearanceWorld``: what the stages ask of the obstacle world, typed structurally (``World`` is one).

The one protocol of the planner's world queries: stage 1's cost and refinement, certification and
stage 3's smoothing and repair all take a ``ClearanceWorld``, so none of them imports ``World``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.world.scene import FclScene

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@runtime_checkable
class ClearanceWorld(Protocol):
    """Exact clearance of points and segments to the obstacles, the flight region and the fcl scene."""

    margin: float
    bounds_min: FloatArray
    bounds_max: FloatArray

    def clearance(self, points: FloatArray) -> FloatArray: ...

    def inside_bounds(self, points: FloatArray, tol: float = 1e-9) -> BoolArray: ...

    def segment_clearance(self, a: FloatArray, b: FloatArray, cap: float = ..., tolerance: float = ...) -> FloatArray:
        ...

    def segment_clearance_with_owner(
        self, a: FloatArray, b: FloatArray, cap: float = ..., tolerance: float = ...
    ) -> tuple[FloatArray, IntArray]: ...

    def segment_is_clear(
        self, a: FloatArray, b: FloatArray, clearance: float | FloatArray, resolution: float = 1e-7
    ) -> BoolArray: ...

    def obstacle_name(self, index: int) -> str: ...

    @property
    def scene(self) -> FclScene: ...
