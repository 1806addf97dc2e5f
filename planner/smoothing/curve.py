"""The flown geometry of one leg: r(xi), 0 <= xi <= 1, as a scipy B-spline (eq. 23).

Degree 3 for every smoothed shape, degree 1 for a polyline flown as such (its interior knots are
corners where the UAV must stop). The class gives what the later steps need: points and derivatives,
curvature by eq. 25, an arc-length table with its inverse xi(s), and a certification polyline whose
distance to the curve is bounded, so certifying the polyline at ``margin + bound`` certifies the curve.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline, CubicHermiteSpline

from planner.model import Spline

FloatArray = NDArray[np.float64]

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(3)
_ARC_STEP = 0.5  # metres between arc-length table nodes
_MAX_TURN = 0.05  # radians of turning per arc-length table interval, at most (refined where sharper)
_REFINE_ROUNDS = 12


def chord_parameters(points: FloatArray) -> FloatArray:
    """Chord-length parameterisation of a point sequence on [0, 1]."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return cum / cum[-1] if cum[-1] > 0 else np.linspace(0.0, 1.0, len(points))


def dedupe(points: FloatArray, tol: float = 1e-9) -> FloatArray:
    """The polyline without repeated consecutive points."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > tol])
    out: FloatArray = p[keep]
    return out


class Curve:
    """A leg's geometry: a B-spline of degree 1 or 3 over xi in [0, 1] with 3-D control points."""

    def __init__(self, spline: BSpline, corners: FloatArray | None = None,
                 arc: tuple[FloatArray, FloatArray] | None = None) -> None:
        """``arc``: the curve's ``arc_table()`` when known already (a stored leg keeps it), else built on first use."""
        self.spline = spline
        self.degree = int(spline.k)
        self.corners: FloatArray = np.zeros(0) if corners is None else np.asarray(corners, dtype=np.float64)
        self._arc: tuple[FloatArray, FloatArray] | None = arc
        self._inverse: CubicHermiteSpline | None = None

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def from_polyline(cls, points: FloatArray) -> Curve:
        """The polyline itself (degree 1, chord-length knots): its turning vertices are corners."""
        p = dedupe(points)
        if len(p) < 2:
            raise ValueError("a leg polyline needs two distinct points")
        xi = chord_parameters(p)
        knots = np.concatenate([[0.0], xi, [1.0]])
        seg = np.diff(p, axis=0)
        u = seg / np.linalg.norm(seg, axis=1)[:, None]
        turning = np.einsum("ij,ij->i", u[:-1], u[1:]) < 1.0 - 1e-9
        return cls(BSpline(knots, p, 1), xi[1:-1][turning])

    @classmethod
    def from_bezier_pieces(cls, pieces: list[FloatArray]) -> Curve:
        """A chain of cubic Bezier pieces (each (4, 3), joined end to start) as one B-spline.

        Knots of multiplicity 3 make the B-spline exactly the chain; each piece's parameter length is
        chosen so that |r'| is the same on both sides of every joint (the joints are G1 by
        construction), which keeps the arc-length map smooth.
        """
        spans = []
        for b in pieces:
            first = float(np.linalg.norm(b[1] - b[0]))
            spans.append(max(first, 1e-9) * 3.0)  # |r'(0)| = 3 |b1 - b0| / span  ->  span ~ 3 |b1 - b0|
        total = float(np.sum(spans))
        u = np.concatenate([[0.0], np.cumsum(spans) / total])
        u[-1] = 1.0
        knots = np.concatenate([[0.0] * 4, np.repeat(u[1:-1], 3), [1.0] * 4])
        ctrl = np.vstack([pieces[0][:1], *[b[1:] for b in pieces]])
        return cls(BSpline(knots, ctrl, 3))

    # -- evaluation --------------------------------------------------------------------------

    @property
    def control_points(self) -> FloatArray:
        c: FloatArray = np.asarray(self.spline.c, dtype=np.float64)
        return c

    @property
    def start(self) -> FloatArray:
        out: FloatArray = self.control_points[0]
        return out

    @property
    def end(self) -> FloatArray:
        out: FloatArray = self.control_points[-1]
        return out

    def points(self, xi: FloatArray) -> FloatArray:
        out: FloatArray = self.spline(np.clip(xi, 0.0, 1.0))
        return out

    def d1(self, xi: FloatArray) -> FloatArray:
        out: FloatArray = self.spline(np.clip(xi, 0.0, 1.0), nu=1)
        return out

    def d2(self, xi: FloatArray) -> FloatArray:
        if self.degree < 2:
            return np.zeros((len(np.atleast_1d(xi)), 3))
        out: FloatArray = self.spline(np.clip(xi, 0.0, 1.0), nu=2)
        return out

    def tangent(self, xi: FloatArray) -> FloatArray:
        d = self.d1(xi)
        out: FloatArray = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-300)
        return out

    def start_tangent(self) -> FloatArray:
        out: FloatArray = self.tangent(np.array([0.0]))[0]
        return out

    def end_tangent(self) -> FloatArray:
        d = self.d1(np.array([1.0]))[0] if self.degree > 1 else self.control_points[-1] - self.control_points[-2]
        out: FloatArray = d / max(float(np.linalg.norm(d)), 1e-300)
        return out

    def curvature(self, xi: FloatArray) -> FloatArray:
        """Eq. 25: kappa = |r' x r''| / |r'|^3 (zero on a polyline's straight pieces)."""
        if self.degree < 2:
            return np.zeros(len(np.atleast_1d(xi)))
        d1, d2 = self.d1(xi), self.d2(xi)
        speed = np.maximum(np.linalg.norm(d1, axis=-1), 1e-300)
        out: FloatArray = np.linalg.norm(np.cross(d1, d2), axis=-1) / speed**3
        return out

    def curvature_vector(self, xi: FloatArray) -> FloatArray:
        """d^2 r / ds^2 = kappa N, the normal part of r'' over |r'|^2."""
        d1, d2 = self.d1(xi), self.d2(xi)
        sq = np.maximum(np.einsum("ij,ij->i", d1, d1), 1e-300)
        along = np.einsum("ij,ij->i", d1, d2) / sq
        out: FloatArray = (d2 - along[:, None] * d1) / sq[:, None]
        return out

    def breakpoints(self) -> FloatArray:
        """The distinct knots in [0, 1]: the ends of the polynomial spans."""
        return np.unique(np.clip(np.asarray(self.spline.t, dtype=np.float64), 0.0, 1.0))

    def max_curvature(self) -> float:
        """The maximum of eq. 25 over a fine parameter grid (every span, including its ends)."""
        if self.degree < 2:
            return 0.0
        xi = self.arc_table()[0]
        mid = (xi[:-1] + xi[1:]) / 2.0
        return float(max(self.curvature(xi).max(), self.curvature(mid).max()))

    # -- arc length --------------------------------------------------------------------------

    def arc_table(self) -> tuple[FloatArray, FloatArray]:
        """Nodes xi (every ~0.5 m, finer where the curve bends sharply, all breakpoints included) and
        the arc length s at each."""
        if self._arc is None:
            self._arc = self._build_arc_table()
        return self._arc

    def _build_arc_table(self) -> tuple[FloatArray, FloatArray]:
        br = self.breakpoints()
        xs: list[FloatArray] = []
        for a, b in itertools.pairwise(br):
            if b <= a:
                continue
            coarse = self.points(np.linspace(a, b, 9))
            est = float(np.linalg.norm(np.diff(coarse, axis=0), axis=1).sum())
            n = max(2, math.ceil(est / _ARC_STEP)) if self.degree > 1 else 1
            xs.append(np.linspace(a, b, n + 1)[:-1])
        xi = np.concatenate([*xs, [1.0]])
        ds = self._gauss_lengths(xi)
        if self.degree > 1:
            for _ in range(_REFINE_ROUNDS):  # resolve sharp bends: turning per interval <= _MAX_TURN
                mid = (xi[:-1] + xi[1:]) / 2.0
                kappa = np.maximum(np.maximum(self.curvature(xi[:-1]), self.curvature(xi[1:])), self.curvature(mid))
                split = kappa * ds > _MAX_TURN
                if not split.any():
                    break
                xi = np.sort(np.concatenate([xi, mid[split]]))
                ds = self._gauss_lengths(xi)
        return xi, np.concatenate([[0.0], np.cumsum(ds)])

    def _gauss_lengths(self, xi: FloatArray) -> FloatArray:
        """Arc length of each interval of xi (3-point Gauss-Legendre on |r'|)."""
        lo, hi = xi[:-1], xi[1:]
        half, mid = (hi - lo) / 2.0, (hi + lo) / 2.0
        nodes = mid[:, None] + half[:, None] * _GAUSS_X[None, :]
        speed = np.linalg.norm(self.d1(nodes.ravel()), axis=1).reshape(nodes.shape)
        out: FloatArray = half * (speed @ _GAUSS_W)
        return out

    @property
    def length(self) -> float:
        return float(self.arc_table()[1][-1])

    def xi_of_s(self, s: FloatArray) -> FloatArray:
        """The inverse of the arc-length map (C1 Hermite interpolation with dxi/ds = 1/|r'|)."""
        if self._inverse is None:
            xi, sv = self.arc_table()
            keep = np.concatenate([[True], np.diff(sv) > 1e-12])
            xi, sv = xi[keep], sv[keep]
            speed = np.maximum(np.linalg.norm(self.d1(xi), axis=1), 1e-12)
            if self.degree == 1:
                speed = np.full_like(speed, sv[-1])  # chord-length parameter: |r'| is the total length
            self._inverse = CubicHermiteSpline(sv, xi, 1.0 / speed)
        out: FloatArray = np.clip(self._inverse(np.clip(s, 0.0, self.length)), 0.0, 1.0)
        return out

    def at_s(self, s: FloatArray) -> FloatArray:
        return self.points(self.xi_of_s(s))

    # -- certification -----------------------------------------------------------------------

    def certification_polyline(self, tol: float = 0.05) -> tuple[FloatArray, FloatArray, float]:
        """A polyline through points of the curve, their parameters, and a bound on the distance.

        On a span of a cubic, r'' is linear, so |r''| <= M2 = max at the span ends, and the curve
        stays within M2 h^2 / 8 of each chord of parameter length h: that is the returned bound.
        """
        if self.degree == 1:
            return self.control_points.copy(), np.asarray(self.spline.t[1:-1], dtype=np.float64), 0.0
        br = self.breakpoints()
        xs: list[FloatArray] = []
        bound = 0.0
        for a, b in itertools.pairwise(br):
            if b <= a:
                continue
            ends = np.array([a, b - (b - a) * 1e-9])
            m2 = float(np.linalg.norm(self.d2(ends), axis=1).max())
            n = max(1, math.ceil((b - a) * math.sqrt(m2 / (8.0 * tol)))) if m2 > 0 else 1
            h = (b - a) / n
            bound = max(bound, m2 * h * h / 8.0)
            xs.append(np.linspace(a, b, n + 1)[:-1])
        xi = np.concatenate([*xs, [1.0]])
        pts = self.points(xi)
        pts[0], pts[-1] = self.start, self.end
        return pts, xi, bound

    def to_model(self) -> Spline:
        """The contract form: knot vector, control points, degree."""
        return Spline(
            degree=self.degree,
            knots=[float(v) for v in self.spline.t],
            control_points=[(float(x), float(y), float(z)) for x, y, z in self.control_points],
        )
