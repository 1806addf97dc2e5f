"""Shape metrics shared by every method, so Table 2 compares like with like.

Max curvature uses one discrete estimator for all four methods: the Menger curvature (the inverse
radius of the circle through three points) of r(s - h), r(s), r(s + h) at arc-length spacing
h = 1 m, taken at every 0.25 m of arc length and at every corner. On a smooth curve it tends to
eq. 25 as h -> 0; at a polyline corner of turning angle theta <= 90 deg it reads 2 sin(theta / 2) / h,
the curvature of the circle through the corner and its neighbours 1 m away (sharper corners can read
somewhat more off-centre). A polyline's true curvature at a corner is infinite; this is its finite proxy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.smoothing.curve import Curve

FloatArray = NDArray[np.float64]

MENGER_SPACING = 1.0  # h, metres
MENGER_STEP = 0.25  # metres between evaluation points


def menger_curvature(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """1 / circumradius of each triangle (a, b, c): 4 area / (|ab| |bc| |ca|); 0 when degenerate."""
    ab, bc, ca = b - a, c - b, a - c
    area2 = np.linalg.norm(np.cross(ab, -ca), axis=1)  # twice the area
    prod = np.linalg.norm(ab, axis=1) * np.linalg.norm(bc, axis=1) * np.linalg.norm(ca, axis=1)
    out: FloatArray = np.where(prod > 1e-300, 2.0 * area2 / np.maximum(prod, 1e-300), 0.0)
    return out


def estimated_max_curvature(curve: Curve, h: float = MENGER_SPACING) -> float:
    """The shared max-curvature estimator of the module docstring, in 1/m."""
    length = curve.length
    if length <= 2.0 * h:
        return 0.0
    s = np.arange(h, length - h, MENGER_STEP)
    if len(curve.corners):
        xi, sv = curve.arc_table()
        s_corner = np.interp(curve.corners, xi, sv)
        s = np.concatenate([s, s_corner[(s_corner >= h) & (s_corner <= length - h)]])
    if len(s) == 0:
        return 0.0
    k = menger_curvature(curve.at_s(s - h), curve.at_s(s), curve.at_s(s + h))
    return float(k.max())


def straightness(curve: Curve) -> float:
    """Path length over the straight start-to-end distance (1 is a straight leg)."""
    d = float(np.linalg.norm(curve.end - curve.start))
    return curve.length / d if d > 0 else float("inf")
