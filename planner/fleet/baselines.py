"""The assignment rules of the paper's Table 1 baselines (routing is shared, see ``solve``).

* cost-greedy: each task independently to the feasible UAV of least surrogate transport cost
  w_ui (eq. 13), whatever the others carry;
* greedy-balance: tasks in decreasing order of weight, each to the feasible UAV whose surrogate
  load after taking it is least (longest-processing-time rule); balance only, no geometry.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def cost_greedy_owner(weights: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """owner[i] = argmin over feasible u of w_ui; -1 for the depot and for tasks nobody can serve."""
    w = np.where(mask, weights, np.inf)
    owner: NDArray[np.int64] = np.argmin(w, axis=0).astype(np.int64)
    owner[~mask.any(axis=0)] = -1
    owner[0] = -1
    return owner


def greedy_balance_owner(weights: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Longest-processing-time assignment on the surrogate loads L_u of eq. 14."""
    m, n1 = weights.shape
    owner = np.full(n1, -1, dtype=np.int64)
    load = np.zeros(m)
    servable = np.nonzero(mask.any(axis=0))[0]
    size = np.where(mask, weights, 0.0).max(axis=0)
    for i in servable[np.argsort(-size[servable], kind="stable")]:
        after = np.where(mask[:, i], load + weights[:, i], np.inf)
        u = int(np.argmin(after))
        owner[i] = u
        load[u] += weights[u, i]
    return owner
