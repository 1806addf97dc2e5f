"""The typed value stage 1 hands to stages 2 and 3: matrices plus the geometry behind them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.model import FleetInstance

PairKey = tuple[str, int, int]
"""(geometry class, from node, to node); node 0 is the depot, node i the i-th task."""


@dataclass(frozen=True)
class PairwisePaths:
    """Stage 1's result: the fleet instance (eq. 9 matrices) and the certified raw paths.

    ``paths[(cls, p, q)]`` is a (k, 3) polyline from node p to node q, endpoints included, certified
    at the mission's safety margin; a missing key with an entry in ``reasons`` is a forbidden pair.
    """

    instance: FleetInstance
    geometry_class: list[str]  # per UAV, fleet order
    paths: dict[PairKey, NDArray[np.float64]]
    reasons: dict[PairKey, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
