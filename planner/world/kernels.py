"""Exact signed-distance kernels of the obstacle primitives, vectorised with numpy broadcasting.

Every kernel takes query points with a leading batch shape and obstacle parameters that broadcast
against it, and returns the signed Euclidean distance to the solid's surface (negative inside).
A footprint polygon is given as padded edge arrays ``A, B`` of shape (..., E, 2): edge e runs from
``A[e]`` to ``B[e]``; padding edges are degenerate (``A == B``) and change nothing.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def polygon_sdf2(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Signed 2D distance from points p (..., 2) to a simple polygon (edges a -> b, (..., E, 2)).

    Exact for any simple polygon, convex or not, either orientation: the unsigned part is the
    distance to the nearest edge, the sign comes from the even-odd crossing rule.
    """
    q = p[..., None, :]
    ab = b - a
    aq = q - a
    denom = np.maximum(np.einsum("...i,...i->...", ab, ab), 1e-300)
    t = np.clip(np.einsum("...i,...i->...", aq, ab) / denom, 0.0, 1.0)
    d = aq - t[..., None] * ab
    dist = np.sqrt(np.min(np.einsum("...i,...i->...", d, d), axis=-1))
    ay, by, qy = a[..., 1], b[..., 1], q[..., 1]
    straddles = (ay > qy) != (by > qy)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[..., 0] + (qy - ay) * ab[..., 0] / np.where(straddles, ab[..., 1], 1.0)
    inside = (np.count_nonzero(straddles & (q[..., 0] < x_cross), axis=-1) % 2) == 1
    out: FloatArray = np.where(inside, -dist, dist)
    return out


def extrude(d2: FloatArray, z: FloatArray, z_mid: FloatArray, z_half: FloatArray) -> FloatArray:
    """Exact 3D signed distance of a vertical extrusion, given the footprint's signed 2D distance."""
    dz = np.abs(z - z_mid) - z_half
    outside = np.hypot(np.maximum(d2, 0.0), np.maximum(dz, 0.0))
    return outside + np.minimum(np.maximum(d2, dz), 0.0)


def prism_sdf(
    p: FloatArray, a: FloatArray, b: FloatArray, z_mid: FloatArray, z_half: FloatArray
) -> FloatArray:
    """Signed distance from points (..., 3) to a polygon prism (boxes are 4-edge prisms)."""
    return extrude(polygon_sdf2(p[..., :2], a, b), p[..., 2], z_mid, z_half)


def cylinder_sdf(
    p: FloatArray, center: FloatArray, radius: FloatArray, z_mid: FloatArray, z_half: FloatArray
) -> FloatArray:
    """Signed distance from points (..., 3) to a vertical cylinder."""
    d2 = np.hypot(p[..., 0] - center[..., 0], p[..., 1] - center[..., 1]) - radius
    return extrude(d2, p[..., 2], z_mid, z_half)


def triangle_distance(p: FloatArray, tri: FloatArray) -> FloatArray:
    """Unsigned distance from points (..., 3) to triangles (..., 3, 3) (Ericson's region test)."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    p, a, b, c = np.broadcast_arrays(p, a, b, c)
    ab, ac, ap = b - a, c - a, p - a

    def dot(u: FloatArray, v: FloatArray) -> FloatArray:
        r: FloatArray = np.einsum("...i,...i->...", u, v)
        return r

    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = vb / denom
        w_in = vc / denom
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    closest = a + v_in[..., None] * ab + w_in[..., None] * ac
    region_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    closest = np.where(region_bc[..., None], b + t_bc[..., None] * (c - b), closest)
    region_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    closest = np.where(region_ac[..., None], a + t_ac[..., None] * ac, closest)
    region_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    closest = np.where(region_ab[..., None], a + t_ab[..., None] * ab, closest)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, closest)
    return np.asarray(np.linalg.norm(p - closest, axis=-1), dtype=np.float64)


def winding_number(p: FloatArray, tri: FloatArray) -> FloatArray:
    """Generalised winding number of closed meshes (triangles (T, 3, 3)) at points (n, 3).

    About 1 inside, 0 outside, for either face orientation (the absolute value is used by callers);
    the solid-angle formula of Van Oosterom and Strackee.
    """
    r = tri[None, :, :, :] - p[:, None, None, :]
    ra, rb, rc = r[..., 0, :], r[..., 1, :], r[..., 2, :]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (ra, rb, rc))
    num = np.einsum("...i,...i->...", ra, np.cross(rb, rc))
    den = (
        la * lb * lc
        + np.einsum("...i,...i->...", ra, rb) * lc
        + np.einsum("...i,...i->...", rb, rc) * la
        + np.einsum("...i,...i->...", rc, ra) * lb
    )
    return np.asarray(np.sum(np.arctan2(num, den), axis=-1) / (2.0 * np.pi), dtype=np.float64)
