"""Per-leg smoothing: every method's output is certified, ends at the nodes, and the adaptive
spline is shorter and straighter than the raw path and the two spline baselines."""

from __future__ import annotations

import numpy as np
import pytest

from planner.settings import SmoothingSettings
from planner.smoothing import METHODS, smooth_leg
from planner.smoothing import repair as repair_module
from planner.smoothing.metrics import estimated_max_curvature
from planner.smoothing.shortcut import shortcut
from planner.world.certify import certify
from planner.world.world import World
from tests.planner.smoothing.scene import ZIGZAG, path_length

MARGIN = 5.0
BOUNDS = (np.zeros(3), np.array([400.0, 400.0, 150.0]))


def _dense(leg_curve) -> np.ndarray:  # type: ignore[no-untyped-def]
    return leg_curve.at_s(np.linspace(0.0, leg_curve.length, 20000))


@pytest.mark.parametrize("method", METHODS)
def test_every_method_is_certified_and_ends_at_the_nodes(world: World, method: str) -> None:
    leg = smooth_leg(ZIGZAG, world, MARGIN, 150.0, method, SmoothingSettings(), bounds=BOUNDS)
    assert np.allclose(leg.curve.start, ZIGZAG[0], atol=1e-9)
    assert np.allclose(leg.curve.end, ZIGZAG[-1], atol=1e-9)
    pts = _dense(leg.curve)
    # independent of the repair loop: dense points of the flown curve keep the margin
    assert world.clearance(pts).min() >= MARGIN
    assert pts[:, 2].min() >= -1e-9 and pts[:, 2].max() <= 150.0
    assert leg.min_clearance >= MARGIN


def test_adaptive_beats_raw_and_baselines(world: World) -> None:
    s = SmoothingSettings()
    legs = {m: smooth_leg(ZIGZAG, world, MARGIN, 150.0, m, s, bounds=BOUNDS) for m in METHODS}
    kappa = {m: estimated_max_curvature(leg.curve) for m, leg in legs.items()}
    assert legs["adaptive"].length <= 0.95 * legs["raw"].length
    assert kappa["adaptive"] <= 0.5 * kappa["raw"]
    for base in ("uniform", "fixed-knot"):
        assert legs["adaptive"].length < legs[base].length
        assert kappa["adaptive"] < kappa[base]
    assert legs["adaptive"].max_curvature <= 0.1  # eq. 25 within the UAV's limit here


def test_string_pulling_is_certified_and_tends_to_the_taut_string(world: World) -> None:
    taut = shortcut(ZIGZAG, world, MARGIN, step=2.0, passes=4)
    assert np.allclose(taut[[0, -1]], ZIGZAG[[0, -1]])
    assert len(taut) < len(ZIGZAG)
    assert world.segment_clearance(taut[:-1], taut[1:]).min() >= MARGIN
    assert path_length(taut) < 0.91 * path_length(ZIGZAG)
    leg = smooth_leg(ZIGZAG, world, MARGIN, 150.0, "adaptive", SmoothingSettings(), bounds=BOUNDS)
    assert path_length(taut) - 1e-6 <= leg.length <= 1.01 * path_length(taut)  # at the taut string's length
    assert world.clearance(_dense(leg.curve)).min() >= MARGIN
    assert leg.max_curvature <= 0.1


def test_string_pulling_removes_a_detour_the_paper_variant_keeps(world: World) -> None:
    wander = np.array([[20, 20, 40], [100, 70, 40], [200, 40, 40], [300, 75, 40], [380, 30, 40]], dtype=np.float64)
    chord = float(np.linalg.norm(wander[-1] - wander[0]))  # clear of both obstacles
    s = SmoothingSettings()
    pulled = smooth_leg(wander, world, MARGIN, 150.0, "adaptive", s, bounds=BOUNDS)
    paper = smooth_leg(wander, world, MARGIN, 150.0, "adaptive-paper", s, bounds=BOUNDS)
    assert pulled.length == pytest.approx(chord, abs=0.01)
    assert paper.length > chord + 0.5


def test_fly_through_tangents_are_kept(world: World) -> None:
    t_end = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    leg = smooth_leg(ZIGZAG, world, MARGIN, 150.0, "adaptive", SmoothingSettings(), end_tangent=t_end,
                     bounds=BOUNDS)
    assert leg.tangents_kept
    assert np.allclose(leg.curve.end_tangent(), t_end, atol=1e-9)


def test_unrepairable_leg_falls_back_to_a_certified_shape(world: World, monkeypatch: pytest.MonkeyPatch) -> None:
    # A corner whose segments pass the box at the margin: the uniform spline's corner cut enters it.
    tight = np.array([[100.0, 60.0, 40.0], [185.0, 85.0, 40.0], [200.0, 260.0, 40.0]])
    margin = certify(world, tight, 0.0).min_clearance - 0.01
    monkeypatch.setattr(repair_module, "REPAIR_ATTEMPTS", 0)  # no repair: straight to the fallback
    leg = smooth_leg(tight, world, margin, 150.0, "uniform", SmoothingSettings(), bounds=BOUNDS)
    assert leg.fallback is not None and "raw path" in leg.fallback
    assert world.clearance(_dense(leg.curve)).min() >= margin
    assert np.allclose(leg.curve.end, tight[-1])


def test_repair_fixes_a_corner_cut(world: World) -> None:
    tight = np.array([[100.0, 60.0, 40.0], [185.0, 85.0, 40.0], [200.0, 260.0, 40.0]])
    margin = certify(world, tight, 0.0).min_clearance - 0.01
    leg = smooth_leg(tight, world, margin, 150.0, "uniform", SmoothingSettings(), bounds=BOUNDS)
    assert leg.repairs >= 1  # the plain uniform spline did not certify
    assert world.clearance(_dense(leg.curve)).min() >= margin


def test_bad_polyline_is_a_clear_error(world: World) -> None:
    with pytest.raises(ValueError, match="polyline"):
        smooth_leg(np.zeros((3, 3)), world, MARGIN, 150.0, "adaptive", SmoothingSettings())
    with pytest.raises(ValueError, match="smoothing method"):
        smooth_leg(ZIGZAG, world, MARGIN, 150.0, "bezier", SmoothingSettings())
