"""Feasibility mask (eq. 12), surrogate weights (eq. 13) and surrogate loads / imbalance (eq. 14-15)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.fleet.instance import FleetArrays


def sortie_cost(fa: FleetArrays) -> NDArray[np.float64]:
    """(M, N+1) cost of the isolated sortie 0 -> i -> 0: c_u(0, i) + s_i + c_u(i, 0); column 0 is 0."""
    out: NDArray[np.float64] = fa.arc[:, 0, :] + fa.arc[:, :, 0]
    out[:, 0] = 0.0
    return out


def feasibility_mask(fa: FleetArrays) -> NDArray[np.bool_]:
    """A_{u,i} of eq. 12, shape (M, N+1): UAV u can serve task i as an isolated sortie within B_u."""
    mask = sortie_cost(fa) <= fa.budget[:, None]
    mask[:, 0] = False
    return mask


def surrogate_weights(fa: FleetArrays, lam: float) -> NDArray[np.float64]:
    """w_ui = s_i + lambda (c_u(0, i) + c_u(i, 0)) of eq. 13, shape (M, N+1); column 0 is 0."""
    w: NDArray[np.float64] = fa.service[None, :] + lam * (fa.travel[:, 0, :] + fa.travel[:, :, 0])
    w[:, 0] = 0.0
    return w


def loads(weights: NDArray[np.float64], owner: NDArray[np.int64]) -> NDArray[np.float64]:
    """L_u = sum of w_ui over the tasks assigned to u; ``owner[i]`` is u, or -1 for unassigned/depot."""
    m = weights.shape[0]
    idx = np.nonzero(owner >= 0)[0]
    return np.bincount(owner[idx], weights=weights[owner[idx], idx], minlength=m).astype(np.float64)


def imbalance(load: NDArray[np.float64]) -> float:
    """f_bal of eq. 15: sum of squared deviations from the mean load of eq. 14."""
    return float(np.sum((load - load.mean()) ** 2))


def load_cv(load: NDArray[np.float64]) -> float:
    """Coefficient of variation of the loads, the scale-free form of eq. 15 used as a stop rule."""
    mean = float(load.mean())
    return float(np.sqrt(imbalance(load) / load.size) / mean) if mean > 0 else 0.0
