"""The local path cost of eq. 8, J = a_L L + a_S S + a_R R + a_E E + a_H H, vectorised over a population.

A candidate is the n_waypoints intermediate waypoints between a fixed start and goal, flattened to a
vector x of 3 n_waypoints coordinates inside the search box (the flight region under the ceiling).
The terms, on the polyline p_0 = start, p_1 .. p_W, p_{W+1} = goal (docs/stage1-cost.md):

- L, length: sum of segment lengths, metres;
- S, smoothness: sum over interior vertices of (turn angle^2 + change of climb angle^2), radians^2;
- R, risk: each segment is cut into ``subdivisions`` pieces; a piece of length l whose exact minimum
  clearance c lies within ``risk_distance`` beyond the margin costs (l / risk_distance) rho^2 with
  rho = 1 - (c - margin) / risk_distance: metres flown near the buffered obstacles, in units of the
  risk distance, weighted by how near;
- E, climb effort: total ascent + DESCENT_EFFORT x total descent, metres;
- H, altitude regularisation: RMS deviation of the waypoints from the straight start-goal altitude
  profile (by arc length), metres.

A candidate is infeasible if any piece comes closer than ``margin`` to an obstacle (inside the
buffered set of eq. 1) or any waypoint leaves the box or rises above the ceiling. Infeasible
candidates cost ``penalty_base`` (larger than any feasible cost in the box) plus their violation
(metres inside the buffered set times depth, plus distance outside the box), so they never win and
still rank by how far from feasible they are. All clearances of a population come from one batched
``segment_clearance`` call.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from planner.model import Bounds
from planner.settings import CostWeights
from planner.world.protocol import ClearanceWorld

FloatArray = NDArray[np.float64]
DESCENT_EFFORT = 0.5  # a metre of descent costs half a metre of climb (E)
_EPS = 1e-12


class PathCost:
    """Eq. 8 for one start-goal pair under one geometry class (margin, ceiling)."""

    def __init__(
        self,
        world: ClearanceWorld,
        start: FloatArray,
        goal: FloatArray,
        margin: float,
        ceiling: float,
        bounds: Bounds,
        weights: CostWeights,
        n_waypoints: int,
        risk_distance: float,
        subdivisions: int = 3,
        relative: bool = True,
    ) -> None:
        if n_waypoints < 1:
            raise ValueError(f"n_waypoints must be at least 1 (got {n_waypoints})")
        if margin < 0 or risk_distance < 0:
            raise ValueError(f"margin and risk_distance must be >= 0 (got {margin}, {risk_distance})")
        if subdivisions < 1:
            raise ValueError(f"subdivisions must be at least 1 (got {subdivisions})")
        lo = np.array(bounds.min, dtype=np.float64)
        hi = np.array(bounds.max, dtype=np.float64)
        hi[2] = min(hi[2], ceiling)
        if not hi[2] > lo[2]:
            raise ValueError(f"ceiling {ceiling} must be above the region floor {lo[2]}")
        self.world = world
        self.start = np.asarray(start, dtype=np.float64).reshape(3)
        self.goal = np.asarray(goal, dtype=np.float64).reshape(3)
        self.margin = float(margin)
        self.ceiling = float(hi[2])
        self.weights = weights
        self.n_waypoints = n_waypoints
        self.risk_distance = float(risk_distance)
        self.subdivisions = subdivisions
        self.box_lower, self.box_upper = lo, hi
        self.dim = 3 * n_waypoints
        frac = np.arange(1, n_waypoints + 1, dtype=np.float64)[:, None] / (n_waypoints + 1)
        straight = (self.start + frac * (self.goal - self.start)).reshape(-1)
        self.reference: FloatArray = straight if relative else np.zeros(self.dim)
        self.lower: FloatArray = np.tile(lo, n_waypoints) - self.reference
        self.upper: FloatArray = np.tile(hi, n_waypoints) - self.reference
        self.penalty_base = self._feasible_cost_bound()
        self.evaluations = 0

    # -- encoding ------------------------------------------------------------------------------
    def decode(self, x: FloatArray) -> FloatArray:
        """The polyline (n_waypoints + 2, 3) of a candidate, start and goal included."""
        line: FloatArray = self._polylines(np.asarray(x, dtype=np.float64).reshape(1, self.dim))[0]
        return line

    def encode(self, polyline: FloatArray) -> FloatArray:
        """A candidate vector from any polyline from start to goal (e.g. a roadmap path).

        With no more interior vertices than waypoints, every vertex is kept and the spare waypoints
        are placed on the longest segments (the geometry is unchanged); with more, the vertices that
        change the shape least are dropped first (Visvalingam-Whyatt).
        """
        p = np.asarray(polyline, dtype=np.float64).reshape(-1, 3)
        if len(p) < 2:
            raise ValueError("a polyline needs at least 2 points (start and goal)")
        inner = _simplify(p, self.n_waypoints)
        spare = self.n_waypoints - (len(inner) - 2)
        if spare > 0:
            inner = _densify(inner, spare)
        return np.asarray(inner[1:-1].reshape(-1) - self.reference, dtype=np.float64)

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self, pop: FloatArray) -> FloatArray:
        """J of eq. 8 for every row of ``pop`` (P, dim); infeasible rows cost above every feasible one."""
        terms, violation = self.terms(pop)
        w = self.weights
        j = (w.length * terms["L"] + w.smoothness * terms["S"] + w.risk * terms["R"]
             + w.energy * terms["E"] + w.altitude * terms["H"])
        out: FloatArray = np.where(violation > 0, self.penalty_base + 1.0 + violation, j)
        return out

    def is_feasible(self, x: FloatArray) -> bool:
        """Whether the candidate keeps the margin everywhere and stays in the box under the ceiling."""
        _, violation = self.terms(np.asarray(x, dtype=np.float64).reshape(1, self.dim))
        return bool(violation[0] == 0.0)

    def terms(self, pop: FloatArray) -> tuple[dict[str, FloatArray], FloatArray]:
        """The five terms (each (P,)) and the violation (P,) (0 exactly when feasible)."""
        pop = np.atleast_2d(np.asarray(pop, dtype=np.float64))
        if pop.shape[1] != self.dim:
            raise ValueError(f"candidates must have {self.dim} coordinates (got {pop.shape[1]})")
        self.evaluations += len(pop)
        pts = self._polylines(pop)  # (P, W + 2, 3)
        d = np.diff(pts, axis=1)  # (P, W + 1, 3)
        seg = np.linalg.norm(d, axis=2)
        horiz = np.hypot(d[..., 0], d[..., 1])

        u = d / np.maximum(seg, _EPS)[..., None]
        turn = np.arccos(np.clip(np.einsum("psk,psk->ps", u[:, :-1], u[:, 1:]), -1.0, 1.0))
        turn = np.where((seg[:, :-1] > _EPS) & (seg[:, 1:] > _EPS), turn, 0.0)
        climb = np.arctan2(d[..., 2], horiz)
        smooth = (turn**2 + np.diff(climb, axis=1) ** 2).sum(axis=1)

        clearance, piece = self._piece_clearance(pts, seg)
        if self.risk_distance > 0:
            rho = np.clip(1.0 - (clearance - self.margin) / self.risk_distance, 0.0, 1.0)
            risk = (piece[..., None] * rho**2).sum(axis=(1, 2)) / self.risk_distance
        else:
            risk = np.zeros(len(pop))

        dz = d[..., 2]
        effort = np.maximum(dz, 0.0).sum(axis=1) + DESCENT_EFFORT * np.maximum(-dz, 0.0).sum(axis=1)

        along = np.cumsum(seg, axis=1)[:, :-1] / np.maximum(seg.sum(axis=1, keepdims=True), _EPS)
        z_ref = self.start[2] + along * (self.goal[2] - self.start[2])
        altitude = np.sqrt(np.mean((pts[:, 1:-1, 2] - z_ref) ** 2, axis=1))

        inside = (piece[..., None] * np.maximum(self.margin - clearance, 0.0)).sum(axis=(1, 2))
        inside += (np.maximum(self.margin - clearance, 0.0) > 0).any(axis=(1, 2)) * 1e-6
        outside = (np.maximum(self.box_lower - pts, 0.0) + np.maximum(pts - self.box_upper, 0.0)).sum(axis=(1, 2))
        violation = inside + outside
        terms = {"L": seg.sum(axis=1), "S": smooth, "R": risk, "E": effort, "H": altitude}
        return terms, violation

    # -- internals -----------------------------------------------------------------------------
    def _polylines(self, pop: FloatArray) -> FloatArray:
        n = len(pop)
        inner = (pop + self.reference).reshape(n, self.n_waypoints, 3)
        ends = np.broadcast_to(self.start, (n, 1, 3)), np.broadcast_to(self.goal, (n, 1, 3))
        return np.concatenate([ends[0], inner, ends[1]], axis=1)

    def _piece_clearance(self, pts: FloatArray, seg: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Exact minimum clearance (P, W + 1, k) of every piece of every segment, in one world call."""
        k = self.subdivisions
        a, b = pts[:, :-1], pts[:, 1:]
        t = np.arange(k + 1, dtype=np.float64) / k
        cuts = a[:, :, None, :] + t[None, None, :, None] * (b - a)[:, :, None, :]  # (P, S, k + 1, 3)
        cap = self.margin + self.risk_distance
        c = self.world.segment_clearance(
            cuts[:, :, :-1].reshape(-1, 3), cuts[:, :, 1:].reshape(-1, 3), cap=cap
        )
        return np.asarray(c, dtype=np.float64).reshape(*seg.shape, k), seg / k

    def _feasible_cost_bound(self) -> float:
        """An upper bound of J over every feasible candidate in the box (the penalty floor)."""
        w = self.weights
        span = self.box_upper - self.box_lower
        reach = float(np.linalg.norm(span)) + float(np.linalg.norm(self.goal - self.start))
        length = (self.n_waypoints + 1) * reach
        smooth = self.n_waypoints * 2.0 * math.pi**2
        risk = length / self.risk_distance if self.risk_distance > 0 else 0.0
        effort = (1.0 + DESCENT_EFFORT) * length
        altitude = float(span[2]) + abs(float(self.goal[2] - self.start[2])) + reach
        bound = (w.length * length + w.smoothness * smooth + w.risk * risk + w.energy * effort
                 + w.altitude * altitude)
        return 2.0 * bound + 1.0


def _simplify(p: FloatArray, keep_inner: int) -> FloatArray:
    """Drop interior vertices of least triangle area until at most ``keep_inner`` remain."""
    pts = [q for i, q in enumerate(p) if i == 0 or np.linalg.norm(q - p[i - 1]) > 1e-9]
    if len(pts) == 1:
        pts.append(p[-1])
    while len(pts) - 2 > keep_inner:
        areas = [0.5 * float(np.linalg.norm(np.cross(pts[i] - pts[i - 1], pts[i + 1] - pts[i - 1])))
                 for i in range(1, len(pts) - 1)]
        del pts[1 + int(np.argmin(areas))]
    return np.array(pts)


def _densify(p: FloatArray, extra: int) -> FloatArray:
    """Insert ``extra`` points on the segments, each split evenly, longest segments first."""
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    splits = np.zeros(len(seg), dtype=np.int64)
    for _ in range(extra):  # give the next point to the segment whose pieces are currently longest
        splits[int(np.argmax(seg / (splits + 1)))] += 1
    out = [p[0]]
    for i, n in enumerate(splits):
        for j in range(1, n + 1):
            out.append(p[i] + (p[i + 1] - p[i]) * j / (n + 1))
        out.append(p[i + 1])
    return np.array(out)
