"""Bench-only fleet instances: a simple asymmetric travel-time model on scenario task positions.

Used until (and wherever) stage 1's obstacle-aware matrices are not available: travel time is the
horizontal distance over the UAV's speed plus the climb or descent time at its rates, so c(p, q) and
c(q, p) differ whenever the nodes' heights differ. Never imported by the product.
"""

from __future__ import annotations

import math

from planner.model import FleetInstance, Mission
from planner.scenarios import generate


def synthetic_instance(mission: Mission) -> FleetInstance:
    """The fleet instance of ``mission`` under the straight-line, rate-limited travel-time model."""
    pos = mission.node_positions()
    n1 = len(pos)
    cost: list[list[list[float | None]]] = []
    for uav in mission.fleet:
        matrix: list[list[float | None]] = []
        for p in pos:
            row: list[float | None] = []
            for q in pos:
                horizontal = math.dist(p[:2], q[:2]) / uav.max_speed
                dz = q[2] - p[2]
                vertical = dz / uav.max_climb_rate if dz > 0 else -dz / uav.max_descent_rate
                row.append(round(horizontal + vertical, 3))
            matrix.append(row)
        cost.append(matrix)
    return FleetInstance(
        n_tasks=n1 - 1,
        n_uavs=len(mission.fleet),
        beta=mission.objective.beta,
        service_time=[0.0, *(t.service_time for t in mission.tasks)],
        budget=[u.endurance for u in mission.fleet],
        cost=cost,
        nodes=mission.node_ids(),
        uavs=[u.id for u in mission.fleet],
        positions=list(pos),
    )


def synthetic_preset(preset: str, seed: int) -> FleetInstance:
    """``synthetic_instance`` of the lead's seeded scenario ``preset``."""
    return synthetic_instance(generate(preset, seed))
