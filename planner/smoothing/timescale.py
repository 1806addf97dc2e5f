"""Time scaling: the fastest speed profile along arc length within the UAV's limits.

A forward-backward pass over a fine arc-length grid (every <= 0.5 m, corners included) of the
route's legs, joined where the UAV flies through a node. The limits at each grid point:

- speed:       v <= SPEED_SHARE * v_max
- climb rate:  v T_z <= LIMIT_SHARE * climb rate, and -v T_z <= LIMIT_SHARE * descent rate
- lateral:     v^2 kappa <= LIMIT_SHARE * a_max (the geometric curvature sets a speed)
- tangential:  |dv/dt| <= sqrt((LIMIT_SHARE a_max)^2 - (v^2 kappa)^2), so the total acceleration
               (tangential and lateral together) stays within a_max (the "friction circle");
and v = 0 at stops (depot, nodes with a service time, corners of a polyline, nodes where the two
legs' tangents differ). Between grid points kappa and T_z are taken at their maximum over the point
and the two neighbouring midpoints, so the limits hold between grid points too. With constant
tangential acceleration on each interval, dt = 2 ds / (v_i + v_{i+1}) exactly.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.model import UAV
from planner.smoothing.curve import Curve

FloatArray = NDArray[np.float64]

GRID_STEP = 0.5  # metres
LIMIT_SHARE = 0.95  # share of each limit the profile plans to; the rest absorbs discretisation
SPEED_SHARE = 0.995  # of v_max: absorbs the arc-length inverse's error on unevenly parameterised curves


@dataclass(frozen=True)
class LegProfile:
    """The timed traversal of one leg: arc length s, speed v and time t (from leg start) on a grid."""

    curve: Curve
    s: FloatArray
    v: FloatArray
    t: FloatArray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def state(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Arc length, speed and tangential acceleration at leg times tau (constant accel per interval)."""
        tau = np.clip(tau, 0.0, self.duration)
        i = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.t) - 2)
        dt = self.t[i + 1] - self.t[i]
        acc = np.where(dt > 0, (self.v[i + 1] - self.v[i]) / np.where(dt > 0, dt, 1.0), 0.0)
        h = tau - self.t[i]
        s = np.minimum(self.s[i] + self.v[i] * h + 0.5 * acc * h * h, self.s[i + 1])
        v = np.clip(self.v[i] + acc * h, 0.0, None)
        return s, v, acc


def _leg_grid(curve: Curve) -> tuple[FloatArray, FloatArray]:
    """Arc-length grid of one leg: every <= 0.5 m, the curve's arc-length table nodes (dense where it
    bends sharply), corners included, at least two intervals between corners."""
    length = curve.length
    xi_tab, s_tab = curve.arc_table()
    cuts = np.concatenate([[0.0], np.interp(curve.corners, xi_tab, s_tab), [length]])
    parts = []
    for a, b in itertools.pairwise(cuts):
        n = max(2, math.ceil((b - a) / GRID_STEP))
        parts.append(np.linspace(a, b, n + 1)[:-1])
    s = np.concatenate([*parts, [length]])
    s = np.unique(np.concatenate([s, s_tab]))  # the table is refined where the curve bends sharply
    s = s[np.concatenate([[True], np.diff(s) > 1e-6])]
    corner = np.zeros(len(s), dtype=bool)
    idx = np.clip(np.searchsorted(s, cuts[1:-1]), 1, len(s) - 1)
    idx = np.where(np.abs(s[idx - 1] - cuts[1:-1]) < np.abs(s[idx] - cuts[1:-1]), idx - 1, idx)  # nearest
    corner[idx] = True
    return s, corner


def _local_max(point: FloatArray, mid: FloatArray) -> FloatArray:
    """Per grid point, the max of its value and the two neighbouring interval midpoints."""
    left = np.concatenate([[mid[0]], mid])
    right = np.concatenate([mid, [mid[-1]]])
    out: FloatArray = np.maximum(point, np.maximum(left, right))
    return out


def _pass(v: FloatArray, cap: FloatArray, ds: FloatArray, kappa: FloatArray, accel: float) -> FloatArray:
    """One forward pass: v_{i+1}^2 = min(cap^2, largest x with x - v_i^2 <= 2 ds sqrt(A^2 - (x kappa)^2))."""
    out, caps, steps, curv = v.tolist(), cap.tolist(), ds.tolist(), kappa.tolist()  # plain floats: fast loop
    a2 = accel * accel
    for i, (h, k) in enumerate(zip(steps, curv, strict=True)):
        v2 = out[i] * out[i]
        c = 4.0 * h * h * k * k
        disc = 4.0 * h * h * ((1.0 + c) * a2 - k * k * v2 * v2)
        x = (v2 + math.sqrt(disc)) / (1.0 + c) if disc > 0 else v2
        out[i + 1] = min(out[i + 1], caps[i + 1], math.sqrt(max(x, 0.0)))
    return np.asarray(out, dtype=np.float64)


def _leg_limits(curve: Curve, uav: UAV, share: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One leg's grid s, its speed cap per grid point (speed, climb, descent, lateral limits; 0 at
    corners) and the curvature bound per interval (max over its ends and midpoint)."""
    s, corner = _leg_grid(curve)
    xi = curve.xi_of_s(s)
    xm = curve.xi_of_s((s[:-1] + s[1:]) / 2.0)
    k_pt, k_mid = curve.curvature(xi), curve.curvature(xm)
    tz_pt, tz_mid = curve.tangent(xi)[:, 2], curve.tangent(xm)[:, 2]
    kappa = _local_max(k_pt, k_mid)
    up = _local_max(np.maximum(tz_pt, 0.0), np.maximum(tz_mid, 0.0))
    down = _local_max(np.maximum(-tz_pt, 0.0), np.maximum(-tz_mid, 0.0))
    a = share * uav.max_accel
    cap = np.full(len(s), SPEED_SHARE * uav.max_speed)
    with np.errstate(divide="ignore"):
        cap = np.minimum(cap, np.where(up > 0, share * uav.max_climb_rate / up, np.inf))
        cap = np.minimum(cap, np.where(down > 0, share * uav.max_descent_rate / down, np.inf))
        cap = np.minimum(cap, np.where(kappa > 0, np.sqrt(a / np.maximum(kappa, 1e-300)), np.inf))
    cap[corner] = 0.0
    return s, cap, np.maximum(np.maximum(k_pt[:-1], k_pt[1:]), k_mid)


def _join_legs(
    grids: list[FloatArray], caps: list[FloatArray], kap_int: list[FloatArray]
) -> tuple[FloatArray, FloatArray, FloatArray, list[int]]:
    """The legs' grids as one route grid: node k+1 is the last point of leg k and the first of leg k+1,
    capped by both legs. Returns arc length, cap, interval curvature and each node's grid index."""
    offsets = [0]
    s_all, cap_all, k_all = [grids[0]], [caps[0]], [kap_int[0]]
    for j in range(1, len(grids)):
        joint = min(cap_all[-1][-1], caps[j][0])
        cap_all[-1] = cap_all[-1].copy()
        cap_all[-1][-1] = joint
        offsets.append(offsets[-1] + len(grids[j - 1]) - 1)
        s_all.append(grids[j][1:] + (s_all[-1][-1]))
        cap_all.append(caps[j][1:])
        k_all.append(kap_int[j])
    s_cat, cap_cat, k_cat = np.concatenate(s_all), np.concatenate(cap_all), np.concatenate(k_all)
    return s_cat, cap_cat, k_cat, [*offsets, len(s_cat) - 1]


def time_scale(
    curves: Sequence[Curve], uav: UAV, stops: Sequence[bool], share: float = LIMIT_SHARE
) -> list[LegProfile]:
    """Speed profiles of consecutive legs; ``stops[k]`` says whether the UAV stops at node k.

    ``len(stops) == len(curves) + 1``; node 0 is the first leg's start.
    """
    if len(stops) != len(curves) + 1:
        raise ValueError(f"stops: need {len(curves) + 1} flags (one per node), got {len(stops)}")
    grids, caps, kap_int = [], [], []
    for curve in curves:
        s, cap, k_int = _leg_limits(curve, uav, share)
        grids.append(s)
        caps.append(cap)
        kap_int.append(k_int)
    s_cat, cap_cat, k_cat, node_idx = _join_legs(grids, caps, kap_int)
    for k, stop in enumerate(stops):
        if stop:
            cap_cat[node_idx[k]] = 0.0
    ds = np.diff(s_cat)
    accel = share * uav.max_accel
    v = _pass(cap_cat.copy(), cap_cat, ds, k_cat, accel)
    v = _pass(v[::-1].copy(), cap_cat[::-1], ds[::-1], k_cat[::-1], accel)[::-1]
    dt = 2.0 * ds / np.maximum(v[:-1] + v[1:], 1e-12)
    t_cat = np.concatenate([[0.0], np.cumsum(dt)])
    out = []
    for j, curve in enumerate(curves):
        a, b = node_idx[j], node_idx[j + 1]
        out.append(LegProfile(curve, s_cat[a : b + 1] - s_cat[a], v[a : b + 1].copy(), t_cat[a : b + 1] - t_cat[a]))
    return out
