"""The motion model of eq. 9: the travel time tau of a polyline path for one UAV.

A path is flown as straight pieces joined by circular arcs at the corners, from rest to rest, with a
trapezoidal speed profile (|dv/dt| <= max_accel) under a piecewise-constant speed limit:

- on a segment with horizontal length h and height change dz (length l): the horizontal speed is at
  most max_speed and the vertical speed at most max_climb_rate (dz > 0) or max_descent_rate (dz < 0),
  so the along-path limit is min(max_speed l / h, rate l / |dz|); hence c(p, q) != c(q, p);
- a corner of turn angle theta is flown as an arc of radius R = max(1 / max_curvature,
  min(R_dev, R_fit)): R_dev is the radius whose arc passes within ``corner_deviation`` of the corner
  vertex and R_fit the one whose tangent points use at most half of each adjacent segment, so a sharp
  corner is flown at the curvature limit and a gentle one as a wide arc (the time is continuous as
  theta -> 0). On the arc the lateral acceleration v^2 / R is at most max_accel, so
  v <= sqrt(max_accel R) (and never above the adjacent segments' limits). The arc's length R theta
  is taken from the polyline centred on the vertex (at most half of each adjacent segment), so the
  timed length is the certified polyline's length and a sharper turn is a longer slow stretch.

The speed profile is the classical forward/backward pass: v^2 may grow or shrink by at most
2 max_accel per metre, starting and ending at rest. See docs/stage1-cost.md for worked examples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.model import UAV

FloatArray = NDArray[np.float64]
_TINY = 1e-9


@dataclass(frozen=True)
class PathGeometry:
    """Per-path segment data, computed once and shared by every UAV (paths padded to one width).

    Zero-length segments are dropped; a padded segment has length 0 and contributes no time.
    """

    length: FloatArray  # (n, S) segment lengths
    horizontal: FloatArray  # (n, S) horizontal lengths
    rise: FloatArray  # (n, S) height changes dz
    turn: FloatArray  # (n, S - 1) turn angle at the corner after segment j, radians (0 when padded)

    @staticmethod
    def of(polylines: Sequence[NDArray[np.float64]]) -> PathGeometry:
        n = len(polylines)
        pts = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in polylines]
        counts = np.array([len(p) for p in pts], dtype=np.int64)
        if n == 0 or counts.sum() == 0:
            z = np.zeros((n, 1))
            return PathGeometry(z, z, z, np.zeros((n, 0)))
        flat = np.concatenate(pts)
        owner = np.repeat(np.arange(n), counts)
        d = np.diff(flat, axis=0)
        seg_len = np.linalg.norm(d, axis=1)
        keep = (owner[1:] == owner[:-1]) & (seg_len > _TINY)
        d, seg_len, seg_owner = d[keep], seg_len[keep], owner[1:][keep]
        per_path = np.bincount(seg_owner, minlength=n)
        width = max(1, int(per_path.max(initial=0)))
        first = np.concatenate([[0], np.cumsum(per_path)[:-1]])
        col = np.arange(seg_len.size) - first[seg_owner]
        length = np.zeros((n, width))
        horizontal = np.zeros((n, width))
        rise = np.zeros((n, width))
        length[seg_owner, col] = seg_len
        horizontal[seg_owner, col] = np.hypot(d[:, 0], d[:, 1])
        rise[seg_owner, col] = d[:, 2]
        turn = np.zeros((n, width - 1))
        if seg_len.size > 1:
            same = seg_owner[1:] == seg_owner[:-1]
            u = d / seg_len[:, None]
            cos = np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0)
            turn[seg_owner[:-1][same], col[:-1][same]] = np.arccos(cos[same])
        return PathGeometry(length, horizontal, rise, turn)


def _segment_limit(g: PathGeometry, uav: UAV) -> FloatArray:
    """Along-path speed limit of each segment from max_speed and the climb / descent rates."""
    with np.errstate(divide="ignore", invalid="ignore"):
        by_speed = np.where(g.horizontal > _TINY, uav.max_speed * g.length / g.horizontal, np.inf)
        rate = np.where(g.rise > 0, uav.max_climb_rate, uav.max_descent_rate)
        by_rate = np.where(np.abs(g.rise) > _TINY, rate * g.length / np.abs(g.rise), np.inf)
    return np.minimum(by_speed, by_rate)


def _pieces(
    g: PathGeometry, uav: UAV, corner_deviation: float
) -> tuple[FloatArray, FloatArray]:
    """Lengths and speed limits of the alternating straight and arc pieces (n, 2 S - 1)."""
    seg_v = _segment_limit(g, uav)
    theta = np.minimum(g.turn, np.pi - 1e-6)
    half_tan = np.tan(0.5 * theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_min = 1.0 / uav.max_curvature
        cos_half = np.cos(0.5 * theta)
        r_dev = np.where(theta > _TINY, corner_deviation * cos_half / (1.0 - cos_half), np.inf)
        room = 0.5 * np.minimum(g.length[:, :-1], g.length[:, 1:])
        r_fit = np.where(theta > _TINY, room / half_tan, np.inf)
        radius = np.maximum(r_min, np.minimum(r_dev, r_fit))
        half_arc = np.where(theta > _TINY, np.minimum(0.5 * radius * theta, room), 0.0)
    arc_v = np.minimum(np.sqrt(uav.max_accel * radius), np.minimum(seg_v[:, :-1], seg_v[:, 1:]))
    cut = np.zeros_like(g.length)
    cut[:, :-1] += half_arc
    cut[:, 1:] += half_arc
    straight = np.maximum(g.length - cut, 0.0)
    arc_len = 2.0 * half_arc
    n, s = g.length.shape
    length = np.zeros((n, 2 * s - 1))
    limit = np.zeros((n, 2 * s - 1))
    length[:, 0::2], limit[:, 0::2] = straight, seg_v
    length[:, 1::2], limit[:, 1::2] = arc_len, arc_v
    return length, limit


def _profile_time(length: FloatArray, limit: FloatArray, accel: float) -> FloatArray:
    """Rest-to-rest time through pieces of constant speed limit (rows are independent paths)."""
    n, k = length.shape
    limit = np.where(length > 0, limit, np.inf)  # an empty piece limits nothing
    boundary_cap = np.minimum(np.concatenate([np.zeros((n, 1)), limit], axis=1),
                              np.concatenate([limit, np.zeros((n, 1))], axis=1))
    boundary_cap[:, 0] = boundary_cap[:, -1] = 0.0
    reach = 2.0 * accel * length
    v2t = np.ascontiguousarray(np.square(np.minimum(boundary_cap, 1e12)).T)  # boundaries x paths
    reach_t = np.ascontiguousarray(reach.T)
    for j in range(1, k + 1):  # forward: how fast can we be after accelerating through piece j-1
        np.minimum(v2t[j], v2t[j - 1] + reach_t[j - 1], out=v2t[j])
    for j in range(k - 1, -1, -1):  # backward: how fast may we be and still brake in time
        np.minimum(v2t[j], v2t[j + 1] + reach_t[j], out=v2t[j])
    v2 = v2t.T
    u_in, u_out = np.sqrt(v2[:, :-1]), np.sqrt(v2[:, 1:])
    peak2 = np.minimum(np.square(np.minimum(limit, 1e12)), 0.5 * (reach + v2[:, :-1] + v2[:, 1:]))
    peak = np.sqrt(np.maximum(peak2, np.maximum(v2[:, :-1], v2[:, 1:])))
    ramp_len = (2.0 * peak2 - v2[:, :-1] - v2[:, 1:]) / (2.0 * accel)
    cruise = np.maximum(length - np.maximum(ramp_len, 0.0), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (2.0 * peak - u_in - u_out) / accel + np.where(cruise > 0, cruise / peak, 0.0)
    total: FloatArray = np.where(length > 0, t, 0.0).sum(axis=1)
    return total


def travel_times(
    polylines: Sequence[NDArray[np.float64]] | PathGeometry,
    uavs: Sequence[UAV],
    corner_deviation: float = 1.0,
) -> FloatArray:
    """tau of every path for every UAV (eq. 9), shape (len(uavs), len(polylines)), seconds.

    Segment geometry is computed once; UAVs with identical limits share one evaluation.
    """
    if corner_deviation <= 0:
        raise ValueError(f"corner_deviation must be positive (got {corner_deviation})")
    g = polylines if isinstance(polylines, PathGeometry) else PathGeometry.of(polylines)
    out = np.zeros((len(uavs), g.length.shape[0]))
    done: dict[tuple[float, ...], int] = {}
    for i, uav in enumerate(uavs):
        key = (uav.max_speed, uav.max_accel, uav.max_climb_rate, uav.max_descent_rate, uav.max_curvature)
        if key in done:
            out[i] = out[done[key]]
            continue
        length, limit = _pieces(g, uav, corner_deviation)
        out[i] = _profile_time(length, limit, uav.max_accel)
        done[key] = i
    return out


def travel_time(polyline: NDArray[np.float64], uav: UAV, corner_deviation: float = 1.0) -> float:
    """tau of one path for one UAV (eq. 9), seconds."""
    return float(travel_times([polyline], [uav], corner_deviation)[0, 0])
