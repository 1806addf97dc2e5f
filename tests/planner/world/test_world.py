"""World geometry: exact clearance agrees with dense sampling and fcl; certification is exact."""

from __future__ import annotations

import math
from typing import Any

import fcl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model import Mission
from planner.world import World
from planner.world.certify import certify

L_SHAPE_CW = [[0, 0], [0, 60], [20, 60], [20, 20], [60, 20], [60, 0]]  # non-convex, clockwise


def mission(obstacles: list[dict[str, Any]]) -> Mission:
    return Mission.model_validate(
        {
            "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
            "bounds": {"min": [-200, -200, 0], "max": [400, 400, 300]},
            "safety_margin": 5.0,
            "depot": {"position": [-150, -150, 0]},
            "tasks": [{"id": "t", "position": [350, 350, 10]}],
            "obstacles": obstacles,
            "fleet": [
                {
                    "id": "u",
                    "max_speed": 10,
                    "max_accel": 3,
                    "max_climb_rate": 3,
                    "max_descent_rate": 2,
                    "max_curvature": 0.2,
                    "endurance": 1000,
                }
            ],
        }
    )


BOX = {"kind": "box", "min": [100, 100, 0], "max": [160, 180, 120]}
PRISM = {"kind": "prism", "polygon": L_SHAPE_CW, "z_min": 10, "z_max": 90}
CYL = {"kind": "cylinder", "center": [250, 50], "radius": 30, "z_min": 40, "z_max": 200}
TETRA = {
    "kind": "mesh",
    "vertices": [[300, 300, 0], [340, 300, 0], [300, 340, 0], [300, 300, 40]],
    "faces": [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
}
ALL = [BOX, PRISM, CYL, TETRA]


@pytest.fixture(scope="module")
def world() -> World:
    return World.from_mission(mission(ALL))


def test_known_values(world: World) -> None:
    p = np.array(
        [
            [130, 140, 130.0],  # 10 above the box roof
            [130, 140, 60],  # inside the box, 30 from the nearest wall
            [10, 10, 50],  # inside the L, 10 from two walls
            [40, 40, 50],  # in the L's notch: 20 from both inner walls
            [250, 50, 20],  # under the elevated cylinder: 20 below its bottom
            [250 + 30 + 3, 50, 100],  # 3 outside its side
            [310, 310, 5],  # inside the tetrahedron, 5 above its base
        ]
    )
    expected = [10, -30, -10, 20, 20, 3, -5]
    np.testing.assert_allclose(world.clearance(p), expected, atol=1e-9)


def test_sign_is_independent_of_orientation() -> None:
    cw = World.from_mission(mission([PRISM]))
    ccw = World.from_mission(mission([{**PRISM, "polygon": L_SHAPE_CW[::-1]}]))
    pts = np.random.default_rng(3).uniform(-30, 90, (500, 3))
    np.testing.assert_allclose(cw.clearance(pts), ccw.clearance(pts), atol=1e-12)


def _surface_samples(w: World, n: int = 400) -> np.ndarray:
    """Dense points on every obstacle surface (from fcl-independent meshes) for a brute-force check."""
    import trimesh

    from planner.world.scene import prism_mesh

    meshes = []
    for ob in w.obstacles:
        if ob.kind == "box":
            lo, hi = np.array(ob.min), np.array(ob.max)
            meshes.append(
                trimesh.creation.box(
                    extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2)
                )
            )
        elif ob.kind == "prism":
            v, f = prism_mesh(np.array(ob.polygon, float), ob.z_min, ob.z_max)
            meshes.append(trimesh.Trimesh(v, f))
        elif ob.kind == "cylinder":
            c = trimesh.creation.cylinder(radius=ob.radius, height=ob.z_max - ob.z_min, sections=720)
            c.apply_translation([*ob.center, (ob.z_min + ob.z_max) / 2])
            meshes.append(c)
        else:
            meshes.append(trimesh.Trimesh(ob.vertices, ob.faces))
    return np.vstack([trimesh.sample.sample_surface_even(m, 20000, seed=1)[0] for m in meshes])


point = st.tuples(st.floats(-150, 380), st.floats(-150, 380), st.floats(0, 260))


@settings(max_examples=60, deadline=None)
@given(st.lists(point, min_size=1, max_size=20))
def test_clearance_agrees_with_fcl_and_dense_sampling(world: World, pts: list[tuple[float, float, float]]) -> None:
    p = np.array(pts)
    c = world.clearance(p)
    surface = SURFACE
    brute = np.sqrt(((p[:, None, :] - surface[None, :, :]) ** 2).sum(-1)).min(1)
    # Dense surface samples are within ~2 m of any surface point here; distance is 1-Lipschitz.
    np.testing.assert_allclose(np.abs(c), brute, atol=2.5)
    assert np.all(np.abs(c) <= brute + 1e-6)  # the exact distance never exceeds a sampled one
    outside = c > 0.5
    manager = world.scene.manager
    for q, ci in zip(p[outside], c[outside], strict=True):
        obj = fcl.CollisionObject(fcl.Sphere(1e-6), fcl.Transform(q))
        data = fcl.DistanceData()
        manager.distance(obj, data, fcl.defaultDistanceCallback)
        # fcl's cylinder distance is approximate (GJK tolerance), hence 1 cm.
        assert abs(data.result.min_distance - ci) < 1e-2


SURFACE = _surface_samples(World.from_mission(mission(ALL)))


segment = st.tuples(point, point)


@settings(max_examples=60, deadline=None)
@given(st.lists(segment, min_size=1, max_size=20))
def test_segment_clearance_is_the_minimum_along_the_segment(world: World, segs: list[Any]) -> None:
    a = np.array([s[0] for s in segs])
    b = np.array([s[1] for s in segs])
    exact = world.segment_clearance(a, b)
    t = np.linspace(0, 1, 4001)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    dense = world.clearance(pts.reshape(-1, 3)).reshape(len(a), -1).min(1)
    step = np.linalg.norm(b - a, axis=1) / 4000
    positive = exact > 0
    assert np.all(exact[positive] <= dense[positive] + 1e-6)  # never above a sampled value
    # Inside an obstacle the sign is exact; the depth may be under-reported for non-convex prisms.
    assert np.all(dense[~positive] <= step[~positive] / 2 + 1e-6)
    # Clearance is 1-Lipschitz, so the sampled minimum is at most half a step above the true one.
    assert np.all(dense[positive] - exact[positive] <= step[positive] / 2 + 1e-6)
    capped = world.segment_clearance(a, b, cap=12.0)
    np.testing.assert_allclose(capped, np.minimum(exact, 12.0), atol=1e-6)
    assert np.array_equal(world.segment_is_clear(a, b, 5.0), exact >= 5.0)


@pytest.mark.parametrize("obstacle", ["box-edge", "cylinder", "roof-edge", "prism-notch"])
@pytest.mark.parametrize("offset", [-0.01, 0.01])
def test_grazing_an_inflated_corner_by_1cm(obstacle: str, offset: float) -> None:
    margin = 5.0
    w = World.from_mission(mission(ALL))
    r = margin + offset
    if obstacle == "box-edge":
        # Diagonal past the vertical edge (160, 180): the inflated corner is a quarter cylinder, so the
        # closest point is the edge itself (a scaled box would reject this path by ~2 m).
        u = np.array([1, -1, 0]) / math.sqrt(2)
        c = np.array([160, 180, 60]) + r * np.array([1, 1, 0]) / math.sqrt(2)
    elif obstacle == "cylinder":
        u = np.array([0, 1, 0.0])
        c = np.array([250 + 30 + r, 50, 120])
    elif obstacle == "roof-edge":
        # Across the roof edge y = 180, z = 120, at 45 degrees in the y-z plane.
        u = np.array([0, 1, -1]) / math.sqrt(2)
        c = np.array([130, 180, 120]) + r * np.array([0, 1, 1]) / math.sqrt(2)
    else:
        # Past the convex corner (20, 60) of the clockwise L, heading into its notch.
        u = np.array([1, -1, 0]) / math.sqrt(2)
        c = np.array([20, 60, 50]) + r * np.array([1, 1, 0]) / math.sqrt(2)
    line = np.array([c - 15 * u, c, c + 15 * u])
    cert = certify(w, line, margin)
    assert cert.min_clearance == pytest.approx(r, abs=1e-6)
    assert cert.ok is (offset > 0), cert


def test_certify_bounds_and_ceiling(world: World) -> None:
    free = np.array([[-150, -150, 0], [-150, -150, 250], [-100, 350, 250]])
    assert certify(world, free, 5.0).ok
    high = certify(world, free, 5.0, ceiling=200.0)
    assert not high.ok and high.index == 1 and "ceiling" in (high.reason or "")
    out = certify(world, np.array([[-150, -150, 0], [-250, -150, 10]]), 5.0)
    assert not out.ok and "bounds" in (out.reason or "")
    through = certify(world, np.array([[0, 140, 60], [300, 140, 60]]), 5.0)
    assert not through.ok and through.min_clearance < 0


def test_fcl_is_a_second_opinion(world: World) -> None:
    """A path fcl finds colliding is rejected even if the analytic check were fooled."""

    rng = np.random.default_rng(0)
    a = rng.uniform(-150, 380, (400, 3)) * [1, 1, 0.5]
    b = rng.uniform(-150, 380, (400, 3)) * [1, 1, 0.5]
    exact = world.segment_clearance(a, b)
    hits = world.scene.capsule_hits(a, b, 5.0)
    decided = np.abs(exact - 5.0) > 1e-2
    assert np.array_equal(hits[decided], exact[decided] < 5.0)
    assert 0 < hits.sum() < len(a)


def test_bad_polygon_is_a_clear_error() -> None:
    bow = {"kind": "prism", "polygon": [[0, 0], [10, 10], [10, 0], [0, 10]], "z_max": 5}
    with pytest.raises(ValueError, match=r"obstacles\[0\]\.polygon"):
        World.from_mission(mission([bow]))


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.01, 50),
    st.floats(-2, 3),
    st.floats(-20, 20),
    st.floats(-5, 5),
    st.floats(0, 0.9),
    st.floats(0.05, 1.0),
    st.floats(1, 500),
)
def test_convex_lower_bound_never_exceeds_the_minimum(
    a: float, c: float, d: float, slope: float, lo: float, width: float, seg_len: float
) -> None:
    """The early-exit bound behind segment_is_clear (and fast certification) must be a true lower bound."""
    from planner.world.world import _GOLDEN, _convex_lower_bound

    def f(t: np.ndarray) -> np.ndarray:  # convex, L-Lipschitz-ish in t: a hyperbola plus a line
        return np.sqrt(a * a + (seg_len * (t - c)) ** 2) + slope * t + d

    hi = lo + width
    x1, x2 = hi - _GOLDEN * width, lo + _GOLDEN * width
    arr = [np.array([v]) for v in (lo, x1, x2, hi)]
    bound = _convex_lower_bound(*arr, *(f(v) for v in arr), np.array([seg_len + abs(slope)]))
    grid = np.linspace(lo, hi, 2001)
    assert bound[0] <= f(grid).min() + 1e-9
