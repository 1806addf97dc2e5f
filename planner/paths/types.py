"""The typed value stage 1 hands to stages 2 and 3: matrices (numpy) plus the geometry behind them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.model import FleetInstance
from planner.paths.travel import FleetProblem

PairKey = tuple[str, int, int]
"""(geometry class, from node, to node); node 0 is the depot, node i the i-th task."""


@dataclass(frozen=True)
class PairwisePaths:
    """Stage 1's result: stage 2's input (eq. 9 matrices as numpy) and the certified raw paths.

    ``paths[(cls, p, q)]`` is a (k, 3) polyline from node p to node q, endpoints included, certified
    at the mission's safety margin; a missing key with an entry in ``reasons`` is a forbidden pair.
    """

    problem: FleetProblem
    geometry_class: list[str]  # per UAV, fleet order
    paths: dict[PairKey, NDArray[np.float64]]
    reasons: dict[PairKey, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def instance(self) -> FleetInstance:
        """The contract's file form of ``problem`` (``gcs matrices`` writes it)."""
        return self.problem.to_instance()
