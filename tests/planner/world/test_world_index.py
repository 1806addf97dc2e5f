"""Point clearance through the 2D obstacle index equals the dense computation, bit for bit."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model import Mission
from planner.world import World
from planner.world.world import INDEXED_POINT_QUERIES
from tests.conftest import SMALL_MISSION, TETRA


def random_world(seed: int, n: int) -> World:
    rng = np.random.default_rng(seed)
    obstacles: list[dict[str, Any]] = [TETRA]
    for k in range(n):
        x, y = rng.uniform(0, 950, 2)
        w, d = rng.uniform(3, 40, 2)
        z0 = float(rng.choice([0.0, 0.0, rng.uniform(5, 40)]))
        z1 = z0 + float(rng.uniform(3, 120))
        kind = k % 3
        if kind == 0:
            obstacles.append({"kind": "box", "min": [x, y, z0], "max": [x + w, y + d, z1]})
        elif kind == 1:
            a, b = w * 0.5, d * 0.4
            obstacles.append({"kind": "prism", "polygon": [[x, y], [x + w, y], [x + w, y + b], [x + a, y + b],
                                                           [x + a, y + d], [x, y + d]], "z_min": z0, "z_max": z1})
        else:
            obstacles.append({"kind": "cylinder", "center": [x, y], "radius": w / 2, "z_min": z0, "z_max": z1})
    m = copy.deepcopy(SMALL_MISSION)
    m["obstacles"] = obstacles
    return World.from_mission(Mission.model_validate(m))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(INDEXED_POINT_QUERIES, 160))
def test_indexed_point_clearance_is_the_dense_one(seed: int, n: int) -> None:
    world = random_world(seed, n)
    assert world._obs_tree is not None
    rng = np.random.default_rng(seed + 1)
    pts = np.column_stack([rng.uniform(-50, 1050, 400), rng.uniform(-50, 1050, 400), rng.uniform(-5, 160, 400)])
    pts[:20, :2] = [s.footprint.representative_point().coords[0] for s in world.solids[:20]]  # some inside
    fast, fast_who = world.clearance_with_owner(pts)
    world._obs_tree = None
    slow, slow_who = world.clearance_with_owner(pts)
    assert np.array_equal(fast, slow)
    same = fast_who == slow_who
    # Where two obstacles are exactly equally near, either owner is right.
    assert np.all(same | np.isclose(fast, slow))
    assert np.any(fast < 0)
