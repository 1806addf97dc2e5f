"""What one leg to smooth is (``LegProblem``) and what one smoothed leg is.

The world is typed structurally (``planner.world.ClearanceWorld``, the planner's one world protocol):
the exact signed clearance of points and, through ``planner.world.certify``, the exact certification.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.smoothing.curve import Curve
from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LegProblem:
    """One leg to smooth: the certified raw polyline and the constraints its smoothed shape must keep.

    ``start_tangent`` / ``end_tangent`` (unit vectors) are set where the UAV flies through the node
    without stopping, so that the velocity direction is continuous across the node.
    """

    raw: FloatArray
    world: ClearanceWorld
    margin: float
    ceiling: float | None
    max_curvature: float
    start_tangent: FloatArray | None = None
    end_tangent: FloatArray | None = None
    bounds: tuple[FloatArray, FloatArray] | None = None  # flight region (lower, upper corner)


@dataclass(frozen=True)
class SmoothedLeg:
    """A certified flown shape of one leg and how it was obtained.

    ``curve`` is what is flown; ``stops`` are the parameters (corners) where the UAV must stop.
    ``max_curvature`` is eq. 25 on the spline (0 on straight pieces; corners are stops, not curvature).
    """

    method: str
    curve: Curve
    raw: FloatArray
    length: float
    raw_length: float
    max_curvature: float
    min_clearance: float
    certified_margin: float
    fallback: str | None
    repairs: int
    curvature_over_limit: bool
    tangents_kept: bool
    compute_time: float  # CPU seconds of this process spent on the leg's geometry
