"""Properties of the curve representation that certification and time scaling rely on."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline

from planner.smoothing.curve import Curve
from planner.smoothing.fit import clamped_knots
from planner.smoothing.metrics import estimated_max_curvature

coords = st.floats(-200, 200, allow_nan=False)


def _distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(np.einsum("pij,ij->pi", points[:, None, :] - a[None], ab) / np.maximum((ab**2).sum(1), 1e-300), 0, 1)
    near = a[None] + t[..., None] * ab[None]
    out: np.ndarray = np.linalg.norm(points[:, None, :] - near, axis=2).min(axis=1)
    return out


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(coords, coords, coords), min_size=4, max_size=9), st.sampled_from([0.05, 0.3, 2.0]))
def test_certification_polyline_bounds_the_curve(ctrl: list[tuple[float, float, float]], tol: float) -> None:
    c = np.asarray(ctrl)
    n = len(c)
    curve = Curve(BSpline(clamped_knots(np.linspace(0, 1, n - 2)[1:-1]), c, 3))
    poly, _, bound = curve.certification_polyline(tol)
    assert bound <= tol + 1e-12
    dense = curve.points(np.linspace(0, 1, 4001))
    assert _distance_to_polyline(dense, poly).max() <= bound + 1e-9


@settings(max_examples=30, deadline=None)
@given(st.floats(0.05, 1.5), st.floats(1.0, 50.0))
def test_menger_estimator_on_a_polyline_corner_and_a_circle(turn: float, radius: float) -> None:
    corner = Curve.from_polyline(np.array([[0.0, 0, 0], [50, 0, 0], [50 + 50 * np.cos(turn), 50 * np.sin(turn), 0]]))
    assert np.isclose(estimated_max_curvature(corner), 2 * np.sin(turn / 2), rtol=1e-6)
    phi = np.linspace(0, np.pi, 400)
    arc = Curve.from_polyline(np.column_stack([radius * np.cos(phi), radius * np.sin(phi), 0 * phi]))
    assert np.isclose(estimated_max_curvature(arc), 1 / radius, rtol=0.05)


def test_arc_length_inverse_is_consistent() -> None:
    c = np.array([[0.0, 0, 0], [30, 5, 0], [60, 40, 10], [90, 45, 20], [120, 10, 20]])
    curve = Curve(BSpline(clamped_knots(np.array([0.5])), c, 3))
    s = np.linspace(0, curve.length, 300)
    pts = curve.at_s(s)
    chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(chords, s[1] - s[0], rtol=2e-3)
