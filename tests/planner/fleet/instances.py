"""Random fleet instances for the stage-2 tests: an asymmetric travel-time model, test-only."""

from __future__ import annotations

import numpy as np

from planner.model import FleetInstance


def random_instance(
    seed: int,
    n_tasks: int,
    n_uavs: int,
    *,
    slack: float = 1.5,
    forbidden: float = 0.0,
    positions: bool = True,
    beta: float = 0.6,
    wind: float = 0.3,
) -> FleetInstance:
    """Tasks in a 1 km square at 10-150 m; per-UAV speed and climb/descent rates; a wind makes the
    horizontal leg direction-dependent too. Budgets are ``slack`` times a fair share of the work;
    a fraction ``forbidden`` of task-task transitions is null."""
    rng = np.random.default_rng(seed)
    pos = np.vstack([[500.0, 500.0, 0.0], np.column_stack([rng.uniform(0, 1000, (n_tasks, 2)),
                                                          rng.uniform(10, 150, n_tasks)])])
    service = np.concatenate([[0.0], rng.choice([0.0, 10.0, 30.0], n_tasks)])
    speed = rng.uniform(8, 16, n_uavs)
    climb, descent = rng.uniform(2, 5, n_uavs), rng.uniform(1.5, 3, n_uavs)
    wind_dir = rng.uniform(0, 2 * np.pi)
    w = wind * np.array([np.cos(wind_dir), np.sin(wind_dir)])
    d = pos[None, :, :2] - pos[:, None, :2]
    dist = np.linalg.norm(d, axis=2)
    unit = d / np.maximum(dist[..., None], 1e-9)
    dz = pos[None, :, 2] - pos[:, None, 2]
    cost = []
    t = np.empty((n_uavs, n_tasks + 1, n_tasks + 1))
    for u in range(n_uavs):
        ground = speed[u] * (1 + unit @ w)  # tailwind faster, headwind slower
        t[u] = dist / ground + np.where(dz > 0, dz / climb[u], -dz / descent[u])
        np.fill_diagonal(t[u], 0.0)
        mat: list[list[float | None]] = [[round(float(v), 3) for v in row] for row in t[u]]
        if forbidden > 0:
            for p in range(1, n_tasks + 1):
                for q in range(1, n_tasks + 1):
                    if p != q and rng.random() < forbidden:
                        mat[p][q] = None
        cost.append(mat)
    sorties = [float(t[u, 0, i] + t[u, i, 0]) for u in range(n_uavs) for i in range(1, n_tasks + 1)]
    sortie = float(np.mean(sorties)) if sorties else 100.0
    share = (service.sum() + 0.5 * sortie * n_tasks) / n_uavs if n_tasks else 100.0
    budget = [float(slack * share * rng.uniform(0.9, 1.1)) + float(sortie) for _ in range(n_uavs)]
    return FleetInstance(
        n_tasks=n_tasks,
        n_uavs=n_uavs,
        beta=beta,
        service_time=service.tolist(),
        budget=budget,
        cost=cost,
        positions=[tuple(map(float, p)) for p in pos] if positions else None,  # type: ignore[misc]
    )
