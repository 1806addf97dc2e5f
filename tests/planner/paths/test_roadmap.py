"""Roadmap seeding and the certified taut refinement."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model import Mission
from planner.paths.roadmap import attach, build_roadmap, path_length, refine, seed_paths
from planner.world import World
from planner.world.certify import certify


def mission(obstacles: list[dict[str, Any]], tasks: list[list[float]]) -> Mission:
    return Mission.model_validate(
        {
            "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
            "bounds": {"min": [0, 0, 0], "max": [400, 400, 100]},
            "safety_margin": 5.0,
            "depot": {"position": tasks[0]},
            "tasks": [{"id": f"t{i}", "position": p} for i, p in enumerate(tasks[1:])],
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


def plan(world: World, points: np.ndarray, clearance: float, ceiling: float) -> list[np.ndarray | None]:
    rm = build_roadmap(world, clearance, ceiling)
    att = attach(world, rm, points, np.minimum(world.clearance(points), clearance))
    return seed_paths(rm, points, att, np.array([[0, 1]]))


def test_around_a_tower_is_within_1_percent_of_the_geodesic() -> None:
    # A cylinder from the ground to the ceiling: the only way is around; the shortest curve is two
    # tangents and an arc of the inflated circle (radius 30 + clearance).
    tower = {"kind": "cylinder", "center": [200, 200], "radius": 30, "z_min": 0, "z_max": 100}
    m = mission([tower], [[80, 200, 50], [320, 200, 50]])
    w = World.from_mission(m)
    pts = np.array(m.node_positions())
    clearance = 6.0
    (seed,) = plan(w, pts, clearance, 100.0)
    assert seed is not None
    (taut,) = refine(w, [seed], np.array([clearance]), 100.0, rounds=12, tries=4)
    r, d = 30 + clearance, 120.0
    geodesic = 2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * math.acos(r / d))
    assert path_length(taut) <= path_length(seed) + 1e-9
    assert geodesic - 1e-6 <= path_length(taut) <= 1.01 * geodesic
    assert certify(w, taut, clearance).ok
    assert np.allclose(taut[0], pts[0]) and np.allclose(taut[-1], pts[1])


def test_over_a_low_roof_beats_around() -> None:
    # A long low wall: flying over it (roof at 20 m + clearance) is far shorter than around.
    wall = {"kind": "box", "min": [190, 20, 0], "max": [210, 380, 20]}
    m = mission([wall], [[100, 200, 15], [300, 200, 15]])
    w = World.from_mission(m)
    pts = np.array(m.node_positions())
    (seed,) = plan(w, pts, 6.0, 100.0)
    assert seed is not None
    (taut,) = refine(w, [seed], np.array([6.0]), 100.0)
    assert taut[:, 2].max() >= 20 + 6.0 - 1e-6
    assert path_length(taut) < 230  # around the wall's end would be > 2 * sqrt(100^2 + 186^2) = 422
    assert certify(w, taut, 6.0).ok


def test_enclosed_goal_has_no_seed() -> None:
    walls = [
        {"kind": "box", "min": [150, 150, 0], "max": [250, 160, 100]},
        {"kind": "box", "min": [150, 240, 0], "max": [250, 250, 100]},
        {"kind": "box", "min": [150, 150, 0], "max": [160, 250, 100]},
        {"kind": "box", "min": [240, 150, 0], "max": [250, 250, 100]},
    ]
    m = mission(walls, [[50, 50, 10], [200, 200, 50]])
    w = World.from_mission(m)
    assert plan(w, np.array(m.node_positions()), 6.0, 100.0) == [None]


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.tuples(st.floats(20, 380), st.floats(20, 380), st.floats(5, 95)), min_size=1, max_size=4),
    st.integers(0, 2**16),
)
def test_refine_never_lengthens_and_keeps_the_clearance(inner: list[tuple[float, float, float]], seed: int) -> None:
    boxes = [
        {"kind": "box", "min": [100, 100, 0], "max": [160, 180, 60]},
        {"kind": "cylinder", "center": [280, 260], "radius": 25, "z_min": 20, "z_max": 90},
    ]
    m = mission(boxes, [[20, 20, 10], [380, 380, 30]])
    w = World.from_mission(m)
    rng = np.random.default_rng(seed)
    line = np.vstack([[20, 20, 10], np.array(inner), [380, 380, 30]])
    line = line + rng.normal(0, 0.5, line.shape) * [0, 0, 0]
    need = float(min(w.segment_clearance(line[:-1], line[1:]).min(), 6.0))
    (out,) = refine(w, [line], np.array([need]), 100.0)
    assert path_length(out) <= path_length(line) + 1e-9
    assert np.array_equal(out[0], line[0]) and np.array_equal(out[-1], line[-1])
    if need > 0:
        assert w.segment_clearance(out[:-1], out[1:]).min() >= need - 1e-9


def _all_pairs_seeds(rm: Any, points: np.ndarray, att: Any, pairs: np.ndarray) -> list[np.ndarray | None]:
    """The seeds as they were computed before the search from the attached corners: Dijkstra from every
    corner (V x V), then per source the best attachment to each corner, per pair the best attachment of q."""
    from scipy.sparse.csgraph import dijkstra

    dist, pred = dijkstra(rm.graph, directed=False, return_predecessors=True)
    out: list[np.ndarray | None] = [None] * len(pairs)
    for p in np.unique(pairs[:, 0]):
        rows = np.flatnonzero(pairs[:, 0] == p)
        via_dist = att.weight[p][:, None] + dist[att.corner[p]]
        via = np.argmin(via_dist, axis=0)
        reach = via_dist[via, np.arange(via_dist.shape[1])]
        q = pairs[rows, 1]
        total = reach[att.corner[q]] + att.weight[q]
        k2 = np.argmin(total, axis=1)
        for r, k in enumerate(rows):
            if not math.isfinite(total[r, k2[r]]):
                continue
            c2 = int(att.corner[q[r], k2[r]])
            c1 = int(att.corner[p, via[c2]])
            chain = [c2]
            while chain[-1] != c1:
                chain.append(int(pred[c1, chain[-1]]))
            out[k] = np.vstack([points[p], rm.corners[chain[::-1]], points[q[r]]])
    return out


@pytest.mark.parametrize("symmetric", [False, True])
def test_the_search_from_the_attached_corners_gives_the_all_pairs_seeds(symmetric: bool) -> None:
    """Same seeds as Dijkstra from every corner, for every pair of 8 nodes: among irregular obstacles, and
    around symmetric boxes where equal chains tie (the tie broken the same way)."""
    rng = np.random.default_rng(7)
    obstacles: list[dict[str, Any]] = [
        {"kind": "box", "min": [120, 90, 0], "max": [170, 230, 70]},
        {"kind": "box", "min": [230, 200, 0], "max": [290, 240, 100]},
        {"kind": "cylinder", "center": [210, 110], "radius": 28, "z_min": 0, "z_max": 100},
        {"kind": "prism", "polygon": [[60, 280], [140, 300], [110, 360]], "z_min": 0, "z_max": 55},
    ]
    nodes = [[20.0, 20.0, 10.0], *[[*rng.uniform(15, 385, 2), float(rng.uniform(5, 60))] for _ in range(7)]]
    if symmetric:
        obstacles = [{"kind": "box", "min": [180, 100 + 80 * i, 0], "max": [220, 140 + 80 * i, 100]} for i in range(3)]
        nodes = [[100.0, 120.0 + 40 * i, 30.0] for i in range(4)] + [[300.0, 120.0 + 40 * i, 30.0] for i in range(4)]
    m = mission(obstacles, nodes)
    w = World.from_mission(m)
    pts = np.array(m.node_positions())
    rm = build_roadmap(w, 6.0, 100.0)
    att = attach(w, rm, pts, np.minimum(w.clearance(pts), 6.0))
    pairs = np.array([(i, j) for i in range(len(pts)) for j in range(len(pts)) if i != j])
    new, old = seed_paths(rm, pts, att, pairs), _all_pairs_seeds(rm, pts, att, pairs)
    assert sum(s is not None and len(s) > 2 for s in new) >= 10  # pairs that really go round an obstacle
    for a, b in zip(new, old, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert a.shape == b.shape and np.array_equal(a, b)
