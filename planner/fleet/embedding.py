"""Horizontal node positions y_i for the spatial partition (eq. 16): given, or embedded by classical MDS.

An instance file need not carry coordinates. Then the fleet-mean travel times are symmetrised,
forbidden pairs are filled by shortest paths through allowed ones, and classical (Torgerson) MDS
places the nodes in the plane so that distances approximate those times.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import shortest_path

from planner.fleet.instance import FleetArrays
from planner.paths.travel import FleetProblem


def symmetric_times(fa: FleetArrays) -> NDArray[np.float64]:
    """(N+1, N+1) symmetrised fleet-mean travel time, forbidden pairs completed by shortest paths."""
    # Sums over UAVs as sums over kinds weighted by their UAV counts (the matrices are stored per kind).
    count = np.bincount(fa.allowed.kind, minlength=len(fa.allowed.data)).astype(np.float64)
    allowed = fa.allowed.data
    total = np.tensordot(count, np.where(allowed, fa.travel.data, 0.0), axes=1)
    n_allowed = np.tensordot(count, allowed.astype(np.float64), axes=1)
    t = total / np.maximum(n_allowed, 1)
    t = np.where(n_allowed > 0, t, np.inf)
    sym = np.minimum(t, t.T)
    sym = np.where(np.isfinite(t) & np.isfinite(t.T), 0.5 * (t + t.T), sym)
    np.fill_diagonal(sym, 0.0)
    if not np.all(np.isfinite(sym)):
        graph = np.where(np.isfinite(sym), sym, 0.0)
        sym = shortest_path(graph, method="D", directed=False)
        finite = sym[np.isfinite(sym)]
        sym[~np.isfinite(sym)] = 2.0 * (finite.max() if finite.size else 1.0)
    return np.asarray(sym, dtype=np.float64)


def classical_mds(dist: NDArray[np.float64], dim: int = 2) -> NDArray[np.float64]:
    """Torgerson MDS: coordinates (n, dim) whose distances best match ``dist`` in the Gram sense."""
    n = dist.shape[0]
    j = np.eye(n) - 1.0 / n
    gram = -0.5 * j @ (dist**2) @ j
    vals, vecs = np.linalg.eigh(gram)
    order = np.argsort(vals)[::-1][:dim]
    vals = np.clip(vals[order], 0.0, None)
    coords = vecs[:, order] * np.sqrt(vals)[None, :]
    # Fix the sign of each axis so the embedding does not depend on the eigensolver's choice.
    for k in range(coords.shape[1]):
        col = coords[:, k]
        if col[np.argmax(np.abs(col))] < 0:
            coords[:, k] = -col
    if coords.shape[1] < dim:
        coords = np.hstack([coords, np.zeros((n, dim - coords.shape[1]))])
    return np.asarray(coords, dtype=np.float64)


def horizontal_positions(instance: FleetProblem, fa: FleetArrays) -> NDArray[np.float64]:
    """y_i in R^2 for every node (row 0 the depot): the instance's x, y when given, else MDS."""
    if instance.positions is not None:
        return np.asarray(instance.positions, dtype=np.float64)[:, :2].copy()
    return classical_mds(symmetric_times(fa))
