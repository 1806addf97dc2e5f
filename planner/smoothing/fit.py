"""Least-squares B-spline fitting with the leg's end constraints (the start of eq. 23-24).

The raw polyline is resampled uniformly in arc length, so its chord-length parameter is xi = s / L.
Control points are written as D = C0 + T x: the end points are fixed (legs end exactly at task
nodes) and, where the UAV flies through a node, the second / second-to-last control points lie on
the node's tangent ray, which makes the velocity direction continuous across the node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline

from planner.smoothing.curve import Curve, chord_parameters, dedupe

FloatArray = NDArray[np.float64]

DEGREE = 3


def resample(raw: FloatArray, step: float, n_min: int = 24, n_max: int = 400) -> tuple[FloatArray, FloatArray]:
    """Points every ~``step`` metres along the polyline and their chord-length parameters."""
    p = dedupe(raw)
    xi_v = chord_parameters(p)
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    n = int(np.clip(np.ceil(length / step) + 1, n_min, n_max))
    xi = np.linspace(0.0, 1.0, n)
    pts = np.column_stack([np.interp(xi, xi_v, p[:, c]) for c in range(3)])
    return xi, pts


def clamped_knots(interior: FloatArray) -> FloatArray:
    """The clamped cubic knot vector [0,0,0,0, interior..., 1,1,1,1]."""
    inner = np.sort(np.asarray(interior, dtype=np.float64))
    return np.concatenate([[0.0] * (DEGREE + 1), inner, [1.0] * (DEGREE + 1)])


def basis(knots: FloatArray, xi: FloatArray, nu: int = 0) -> FloatArray:
    """Matrix (len(xi), n_ctrl) of the nu-th derivatives of the B-spline basis functions at xi."""
    n = len(knots) - DEGREE - 1
    out: FloatArray = BSpline(knots, np.eye(n), DEGREE)(xi, nu=nu)
    return out


@dataclass(frozen=True)
class Constraints:
    """D = C0 + T x (D flattened row-major, 3 values per control point)."""

    c0: FloatArray
    t: FloatArray

    def control_points(self, x: FloatArray) -> FloatArray:
        out: FloatArray = (self.c0 + self.t @ x).reshape(-1, 3)
        return out

    def variables(self, ctrl: FloatArray) -> FloatArray:
        """The x whose D is nearest (least squares) to the given control points."""
        out: FloatArray = np.asarray(np.linalg.lstsq(self.t, ctrl.ravel() - self.c0, rcond=None)[0], dtype=np.float64)
        return out


def end_constraints(
    n_ctrl: int,
    start: FloatArray,
    end: FloatArray,
    start_tangent: FloatArray | None,
    end_tangent: FloatArray | None,
) -> Constraints:
    """Fixed end points; tangent rays for d_1 / d_{m-1} where a tangent is given."""
    c0 = np.zeros(3 * n_ctrl)
    cols: list[FloatArray] = []
    c0[0:3] = start
    c0[-3:] = end
    for j in range(1, n_ctrl - 1):
        ray = start_tangent if j == 1 else end_tangent if j == n_ctrl - 2 else None
        if ray is not None and not (j == 1 and j == n_ctrl - 2):
            base = start if j == 1 else end
            sign = 1.0 if j == 1 else -1.0
            c0[3 * j : 3 * j + 3] = base
            col = np.zeros(3 * n_ctrl)
            col[3 * j : 3 * j + 3] = sign * np.asarray(ray)
            cols.append(col)
        else:
            for c in range(3):
                col = np.zeros(3 * n_ctrl)
                col[3 * j + c] = 1.0
                cols.append(col)
    t = np.column_stack(cols) if cols else np.zeros((3 * n_ctrl, 0))
    return Constraints(c0, t)


def lift(b: FloatArray) -> FloatArray:
    """The basis matrix acting on flattened 3-D control points: kron(B, I3)."""
    out: FloatArray = np.asarray(np.kron(b, np.eye(3)), dtype=np.float64)
    return out


def normal_equations(
    b: FloatArray, w: FloatArray, targets: FloatArray, cons: Constraints
) -> tuple[FloatArray, FloatArray]:
    """H, g of min sum_i w_i^2 |B_i D - y_i|^2 over x (D = C0 + T x), without forming kron(B, I3)."""
    bw = b * (w**2)[:, None]
    c0 = cons.c0.reshape(-1, 3)
    h = cons.t.T @ np.kron(bw.T @ b, np.eye(3)) @ cons.t
    g = cons.t.T @ (bw.T @ (targets - b @ c0)).ravel()
    return h, g


def solve_normal(h: FloatArray, g: FloatArray) -> FloatArray:
    """The minimiser of the quadratic with Hessian h and gradient -g (least-norm if singular)."""
    try:
        out: FloatArray = np.asarray(np.linalg.solve(h, g), dtype=np.float64)
        if np.all(np.isfinite(out)):
            return out
    except np.linalg.LinAlgError:
        pass
    least: FloatArray = np.asarray(np.linalg.lstsq(h, g, rcond=None)[0], dtype=np.float64)
    return least


def constrained_lsq(
    xi: FloatArray,
    targets: FloatArray,
    knots: FloatArray,
    cons: Constraints,
    weights: FloatArray | None = None,
) -> FloatArray:
    """Control points of the weighted least-squares fit to ``targets`` at ``xi`` under ``cons``."""
    if cons.t.shape[1] == 0:
        return cons.control_points(np.zeros(0))
    w = np.ones(len(xi)) if weights is None else weights
    h, g = normal_equations(basis(knots, xi), w, targets, cons)
    return cons.control_points(solve_normal(h, g))


def spline_curve(knots: FloatArray, ctrl: FloatArray) -> Curve:
    return Curve(BSpline(knots, ctrl, DEGREE))


def turning_parameters(raw: FloatArray, min_turn: float = 1e-3) -> FloatArray:
    """Chord-length parameters of the raw polyline's turning vertices (its corners)."""
    p = dedupe(raw)
    if len(p) < 3:
        return np.zeros(0)
    xi = chord_parameters(p)
    seg = np.diff(p, axis=0)
    u = seg / np.linalg.norm(seg, axis=1)[:, None]
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0))
    out: FloatArray = xi[1:-1][turn > min_turn]
    return out


def spread_knots(knots: FloatArray, xi: FloatArray, min_samples: int = 3) -> FloatArray:
    """Interior knots with at least ``min_samples`` samples between neighbours (Schoenberg-Whitney)."""
    gap = min_samples * (xi[1] - xi[0]) if len(xi) > 1 else 0.1
    kept: list[float] = []
    for k in np.sort(knots):
        if gap <= k <= 1.0 - gap and (not kept or k - kept[-1] >= gap):
            kept.append(float(k))
    return np.asarray(kept, dtype=np.float64)
