"""Weighted spatial partition with offset balancing (eq. 16-19).

Each UAV u has a movable anchor q_u, a capability scale varsigma_u and an additive offset omega_u;
task i goes to the feasible UAV of least score D_u(y_i) = |y_i - q_u|^2 / varsigma_u + omega_u.
Offsets follow the surrogate loads (eq. 18) with a decaying step and are re-centred; anchors move to
the centroids of their clusters (eq. 19). Choices where the paper is silent (docs/stage2-fleet.md):

* anchors start at the surrogate-weighted centroids of M angular sectors around the depot, the
  sector boundaries rotated by a seeded random angle;
* varsigma_u = (relative speed of u) * min(1, B_u / fair share of the fleet's surrogate load), the
  relative speed read from the matrices (median ratio of fleet-mean to own sortie travel time);
* eq. 18 is applied to normalised loads (L_u - mean L) / mean L and scaled by the median squared
  anchor distance, so that eta_0 is dimensionless and the same default works for any units;
* "stable assignment" means unchanged for ``STABLE_ROUNDS`` consecutive rounds (offsets keep moving
  while loads differ, so one unchanged round is not yet convergence);
* the partition returned is the most balanced one seen (least f_bal of eq. 15), not merely the last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.fleet.feasibility import imbalance, load_cv, loads, sortie_cost
from planner.fleet.instance import FleetArrays

STABLE_ROUNDS = 5
"""The assignment counts as stable when it has not changed for this many rounds."""


@dataclass(frozen=True)
class Partition:
    """Result of eq. 16-19: owner per node (-1 for the depot and unassignable tasks) and the state."""

    owner: NDArray[np.int64]
    anchors: NDArray[np.float64]
    scale: NDArray[np.float64]
    offsets: NDArray[np.float64]
    iterations: int
    load: NDArray[np.float64]


def capability_scale(fa: FleetArrays, weights: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """varsigma_u from speed (matrix travel times) and endurance (budget against a fair share)."""
    sortie = sortie_cost(fa)[:, 1:] - fa.service[None, 1:]
    ok = mask[:, 1:].all(axis=0) & (sortie > 0).all(axis=0)
    if not ok.any():
        speed = np.ones(fa.n_uavs)
    else:
        ratio = sortie[:, ok].mean(axis=0)[None, :] / sortie[:, ok]
        speed = np.median(ratio, axis=1)
    fair = weights[:, 1:].mean(axis=0).sum() / fa.n_uavs
    endurance = np.minimum(1.0, fa.budget / fair) if fair > 0 else np.ones(fa.n_uavs)
    return np.asarray(np.maximum(speed * endurance, 1e-6), dtype=np.float64)


def _initial_anchors(
    y: NDArray[np.float64], w: NDArray[np.float64], tasks: NDArray[np.int64], m: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    rel = y[tasks] - y[0]
    angle = (np.arctan2(rel[:, 1], rel[:, 0]) - rng.uniform(0, 2 * np.pi)) % (2 * np.pi)
    order = np.argsort(angle, kind="stable")
    cum = np.cumsum(w[order])
    sector = np.minimum((cum - 0.5 * w[order]) / cum[-1] * m, m - 1).astype(np.int64) if cum[-1] > 0 else (
        np.arange(order.size) * m // max(order.size, 1)
    )
    anchors = np.tile(y[0], (m, 1)).astype(np.float64)
    for u in range(m):
        members = order[sector == u]
        if members.size:
            anchors[u] = np.average(y[tasks[members]], axis=0, weights=w[members] + 1e-12)
    return anchors


def weighted_partition(
    fa: FleetArrays,
    y: NDArray[np.float64],
    weights: NDArray[np.float64],
    mask: NDArray[np.bool_],
    *,
    eta0: float,
    gamma: float,
    max_iterations: int,
    tolerance: float,
    rng: np.random.Generator,
) -> Partition:
    """Assign every task that some UAV can serve (eq. 12) to a UAV by eq. 16-19."""
    m, n1 = fa.n_uavs, fa.n_tasks + 1
    tasks = np.nonzero(mask.any(axis=0))[0].astype(np.int64)
    owner = np.full(n1, -1, dtype=np.int64)
    scale = capability_scale(fa, weights, mask)
    offsets = np.zeros(m)
    if tasks.size == 0:
        return Partition(owner, np.tile(y[0], (m, 1)), scale, offsets, 0, np.zeros(m))
    anchors = _initial_anchors(y, weights.mean(axis=0)[tasks], tasks, m, rng)
    feasible = mask[:, tasks].T  # (T, M)
    yt = y[tasks]
    best: tuple[float, NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]] | None = None
    previous = None
    stable = 0
    t = 0
    for t in range(max_iterations):
        choice, chosen = _assign(yt, anchors, scale, offsets, feasible)
        owner[tasks] = choice
        load = loads(weights, owner)
        f_bal = imbalance(load)
        if best is None or f_bal < best[0]:
            best = (f_bal, owner.copy(), anchors.copy(), offsets.copy())
        stable = stable + 1 if previous is not None and np.array_equal(previous, choice) else 0
        if stable >= STABLE_ROUNDS or load_cv(load) <= tolerance:
            break
        previous = choice.copy()
        offsets = _offset_step(offsets, load, chosen, eta0 / (1.0 + gamma * t))
        _move_anchors(anchors, yt, choice)
    assert best is not None
    _, owner, anchors, offsets = best
    return Partition(owner, anchors, scale, offsets, t + 1, loads(weights, owner))


def _assign(
    yt: NDArray[np.float64],
    anchors: NDArray[np.float64],
    scale: NDArray[np.float64],
    offsets: NDArray[np.float64],
    feasible: NDArray[np.bool_],
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Each task to the feasible UAV of least scaled squared distance plus offset, and that scaled distance."""
    dist2 = ((yt[:, None, :] - anchors[None, :, :]) ** 2).sum(axis=2)
    score = dist2 / scale[None, :] + offsets[None, :]  # eq. 16
    score[~feasible] = np.inf
    choice = np.argmin(score, axis=1)  # eq. 17
    return choice, dist2[np.arange(choice.size), choice] / scale[choice]


def _offset_step(
    offsets: NDArray[np.float64], load: NDArray[np.float64], chosen: NDArray[np.float64], eta: float
) -> NDArray[np.float64]:
    """The offsets moved by step ``eta`` against each UAV's load excess (eq. 18), centred on zero;
    ``chosen`` (each task's scaled distance to its UAV) sets the step's scale."""
    mean = load.mean()
    d_scale = float(np.median(chosen)) or 1.0
    offsets = offsets + eta * d_scale * (load - mean) / (mean if mean > 0 else 1.0)  # eq. 18
    offsets -= offsets.mean()
    return offsets


def _move_anchors(anchors: NDArray[np.float64], yt: NDArray[np.float64], choice: NDArray[np.intp]) -> None:
    """Every UAV's anchor to the centroid of its tasks, in place (eq. 19); a UAV with none keeps its own."""
    for u in range(len(anchors)):
        members = choice == u
        if members.any():
            anchors[u] = yt[members].mean(axis=0)
