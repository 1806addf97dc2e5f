"""The smoothing objective of eq. 24 and its minimiser (Gauss-Newton with an active clearance set).

J_sm = eta_1 E_fit + eta_2 E_kappa + eta_3 E_len + eta_4 E_clr, each term a mean over the n samples
xi_i of the leg (uniform in the raw path's chord length):

- E_fit   = mean |r(xi_i) - p_i|^2 / sigma^2 with w_i: deviation from the raw path's point p_i at the
  same chord-length parameter, in units of sigma = FIT_SCALE * raw length (a loose scale: E_len
  straightens the raw path's zigzags, E_clr keeps it in its corridor, E_fit keeps its topology);
  w_i are local weights that clearance repair raises ("tightening the fit").
- E_kappa = mean c_i |r''(xi_i)|^2 / (L^2 kappa_max)^2: the bending energy, the quadratic proxy of
  (kappa / kappa_max)^2 (|r''| ~ kappa L^2 for a chord-length parameter); c_i are reweighted where
  the true curvature by eq. 25 exceeds CURVATURE_TARGET * kappa_max (iteratively reweighted).
- E_len   = mean |r'(xi_i)|^2 / L^2: the Dirichlet energy, >= (length / L)^2 with equality for a
  uniformly parameterised curve, so it shortens the path and keeps the parameter even.
- E_clr   = mean max(0, c_req - d(r(xi_i)))^2 / margin^2 + the same hinge on the distance to the
  flight region's faces: d is the exact signed clearance of the world, c_req = margin + buffer.

All but E_clr are quadratic in the control points; E_clr is linearised at each step with a
finite-difference clearance gradient at the violating samples only (a Gauss-Newton step on the
active set). A step never moves a sample by more than its current clearance less half the margin,
so the curve cannot jump through an obstacle between two evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.settings import SmoothingSettings
from planner.smoothing.fit import Constraints, basis, lift, normal_equations, solve_normal
from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]

FIT_SCALE = 0.5  # sigma / raw length
CURVATURE_TARGET = 0.5  # reweight curvature above this share of kappa_max
GRADIENT_STEP = 1e-3  # metres, finite-difference step of the clearance gradient


@dataclass
class Eq24:
    """One leg's instance of eq. 24 on a fixed knot vector."""

    settings: SmoothingSettings
    world: ClearanceWorld
    xi: FloatArray
    raw_points: FloatArray
    knots: FloatArray
    cons: Constraints
    raw_length: float
    kappa_max: float
    margin: float
    c_req: float
    bounds: tuple[FloatArray, FloatArray] | None = None
    fit_w: FloatArray = field(default_factory=lambda: np.zeros(0))
    curv_w: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        n = len(self.xi)
        if len(self.fit_w) != n:
            self.fit_w = np.ones(n)
        if len(self.curv_w) != n:
            self.curv_w = np.ones(n)
        self.b0 = basis(self.knots, self.xi)
        self.b1 = basis(self.knots, self.xi, 1)
        self.b2 = basis(self.knots, self.xi, 2)
        self.l0 = lift(self.b0) @ self.cons.t
        self.l1 = lift(self.b1) @ self.cons.t
        self.l2 = lift(self.b2) @ self.cons.t
        self.o0 = lift(self.b0) @ self.cons.c0
        self.o1 = lift(self.b1) @ self.cons.c0
        self.o2 = lift(self.b2) @ self.cons.c0
        self.sigma = max(FIT_SCALE * self.raw_length, 1.0)
        self.interior = np.ones(n, dtype=bool)
        self.interior[[0, -1]] = False
        self._ref_pts: FloatArray | None = None
        self._ref_clr: FloatArray = np.zeros(0)

    # -- the four terms ----------------------------------------------------------------------

    def _scales(self) -> tuple[FloatArray, FloatArray, float, float]:
        n, s = len(self.xi), self.settings
        fit = np.sqrt(s.fit_weight / n) * self.fit_w / self.sigma
        curv = np.sqrt(s.curvature_weight / n) * self.curv_w / (self.raw_length**2 * self.kappa_max)
        length = float(np.sqrt(s.length_weight / n)) / self.raw_length
        clr = float(np.sqrt(s.clearance_weight / n)) / max(self.margin, 1.0)
        return fit, curv, length, clr

    def clearance(self, pts: FloatArray) -> FloatArray:
        """Clearance at the samples, exact wherever it can matter (below c_req), else a lower bound.

        Clearance is 1-Lipschitz, so d(p) >= d(p_ref) - |p - p_ref| for the last exactly evaluated
        p_ref of each sample: only samples whose bound falls below c_req are queried again.
        """
        if self._ref_pts is None:
            self._ref_pts, self._ref_clr = pts.copy(), self.world.clearance(pts)
            return self._ref_clr.copy()
        bound = self._ref_clr - np.linalg.norm(pts - self._ref_pts, axis=1)
        need = np.flatnonzero(bound < self.c_req)
        if len(need):
            exact = self.world.clearance(pts[need])
            bound[need] = exact
            self._ref_pts[need] = pts[need]
            self._ref_clr[need] = exact
        out: FloatArray = bound
        return out

    def violations(self, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Hinge amounts (n,) of obstacle clearance and of distance to the region's faces."""
        clr = self.clearance(pts)
        obstacle = np.where(self.interior, np.maximum(0.0, self.c_req - clr), 0.0)
        if self.bounds is None:
            return obstacle, np.zeros(len(pts))
        lo, hi = self.bounds
        face = np.minimum((pts - lo).min(axis=1), (hi - pts).min(axis=1))
        region = np.where(self.interior, np.maximum(0.0, 0.05 - face), 0.0)
        return obstacle, region

    def terms(self, x: FloatArray) -> dict[str, float]:
        """The four weighted terms of eq. 24 at control-point variables x."""
        fit, curv, length, clr = self._scales()
        p = (self.l0 @ x + self.o0).reshape(-1, 3)
        d1 = (self.l1 @ x + self.o1).reshape(-1, 3)
        d2 = (self.l2 @ x + self.o2).reshape(-1, 3)
        ob, reg = self.violations(p)
        return {
            "fit": float(np.sum((fit[:, None] * (p - self.raw_points)) ** 2)),
            "curvature": float(np.sum((curv[:, None] * d2) ** 2)),
            "length": float(np.sum((length * d1) ** 2)),
            "clearance": float(np.sum((clr * ob) ** 2) + np.sum((clr * reg) ** 2)),
        }

    def value(self, x: FloatArray) -> float:
        return float(sum(self.terms(x).values()))

    # -- the minimiser -----------------------------------------------------------------------

    def _linear_part(self) -> tuple[FloatArray, FloatArray]:
        """H, g of the quadratic terms (fit, curvature, length) in x."""
        fit, curv, length, _ = self._scales()
        zero = np.zeros_like(self.raw_points)
        h_f, g_f = normal_equations(self.b0, fit, self.raw_points, self.cons)
        h_c, g_c = normal_equations(self.b2, curv, zero, self.cons)
        h_l, g_l = normal_equations(self.b1, np.full(len(self.xi), length), zero, self.cons)
        return h_f + h_c + h_l, g_f + g_c + g_l

    def _clearance_rows(self, x: FloatArray, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        _, _, _, scale = self._scales()
        ob, reg = self.violations(pts)
        rows: list[FloatArray] = []
        rhs: list[float] = []
        act = np.flatnonzero(ob > 0)
        if len(act):
            h = GRADIENT_STEP
            probe = np.concatenate([pts[act] + h * e for e in np.eye(3)])
            c_at = self.c_req - ob[act]
            grad = (self.world.clearance(probe).reshape(3, -1) - c_at[None, :]).T / h
            gi = (self.b0[act][:, :, None] * grad[:, None, :]).reshape(len(act), -1) @ self.cons.t
            rows.extend(scale * gi)  # d clearance_i / dx, one row per violating sample
            rhs.extend(scale * (ob[act] + gi @ x))
        if self.bounds is not None:
            lo, hi = self.bounds
            for i in np.flatnonzero(reg > 0):
                gaps = np.concatenate([pts[i] - lo, hi - pts[i]])
                axis = int(np.argmin(gaps))
                g = np.zeros(3)
                g[axis % 3] = 1.0 if axis < 3 else -1.0
                gi = np.kron(self.b0[i], g) @ self.cons.t
                rows.append(scale * gi)
                rhs.append(scale * (reg[i] + gi @ x))
        if not rows:
            return np.zeros((0, len(x))), np.zeros(0)
        return np.vstack(rows), np.asarray(rhs)

    def _reweight_curvature(self, x: FloatArray) -> bool:
        """Raise c_i where eq. 25 exceeds the target; whether any weight changed."""
        d1 = (self.l1 @ x + self.o1).reshape(-1, 3)
        d2 = (self.l2 @ x + self.o2).reshape(-1, 3)
        kappa = np.linalg.norm(np.cross(d1, d2), axis=1) / np.maximum(np.linalg.norm(d1, axis=1), 1e-12) ** 3
        ratio = kappa / (CURVATURE_TARGET * self.kappa_max)
        new = np.clip(self.curv_w * np.maximum(1.0, ratio), 1.0, 1e3)
        changed = bool(np.any(new > self.curv_w * (1.0 + 1e-3)))
        self.curv_w = new
        return changed

    def minimise(self, x0: FloatArray, iterations: int = 10) -> FloatArray:
        """Gauss-Newton on eq. 24 from x0, with the anti-tunnelling step bound and backtracking."""
        x = x0.copy()
        h_lin, g_lin = self._linear_part()
        current = self.value(x)
        for _ in range(iterations):
            pts = (self.l0 @ x + self.o0).reshape(-1, 3)
            a_c, b_c = self._clearance_rows(x, pts)
            x_new = solve_normal(h_lin + a_c.T @ a_c, g_lin + a_c.T @ b_c)
            step = x_new - x
            move = np.linalg.norm((self.l0 @ step).reshape(-1, 3), axis=1)
            clr = self.clearance(pts)  # a lower bound where it is not exact: a safe step bound
            allow = np.maximum(clr - 0.5 * self.margin, 0.25 * max(self.margin, 1.0))
            alpha = float(min(1.0, np.min(allow / np.maximum(move, 1e-12))))
            accepted, previous = False, current
            for _ in range(5):
                trial = x + alpha * step
                val = self.value(trial)
                if val < current:
                    x, current, accepted = trial, val, True
                    break
                alpha /= 2.0
            gain = (previous - current) / max(previous, 1e-300)
            reweighted = self._reweight_curvature(x)
            h_lin, g_lin = self._linear_part()
            current = self.value(x)
            if not accepted or alpha * float(np.max(move)) < 1e-3 or (gain < 1e-4 and not reweighted):
                break
        return x
