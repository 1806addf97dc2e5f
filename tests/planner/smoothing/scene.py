"""A small hand-made scene: a box and a cylinder, a zigzag raw path, certified pair paths."""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from planner.world.certify import certify
from planner.world.world import World

FloatArray = NDArray[np.float64]

MISSION = {
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
    "bounds": {"min": [0, 0, 0], "max": [400, 400, 150]},
    "safety_margin": 5.0,
    "depot": {"position": [20, 20, 0]},
    "tasks": [
        {"id": "a", "position": [300, 60, 40], "service_time": 10.0},
        {"id": "b", "position": [330, 330, 50], "service_time": 0.0},
        {"id": "c", "position": [60, 320, 45], "service_time": 5.0},
        {"id": "d", "position": [200, 380, 30], "service_time": 0.0},
    ],
    "obstacles": [
        {"kind": "box", "min": [120, 90, 0], "max": [180, 210, 120]},
        {"kind": "cylinder", "center": [250, 250], "radius": 30, "z_min": 0, "z_max": 150},
    ],
    "fleet": [
        {"id": "u1", "max_speed": 15, "max_accel": 4, "max_climb_rate": 5, "max_descent_rate": 3,
         "max_curvature": 0.1, "endurance": 2000},
        {"id": "u2", "max_speed": 12, "max_accel": 3, "max_climb_rate": 4, "max_descent_rate": 3,
         "max_curvature": 0.12, "endurance": 2000},
        {"id": "u3", "max_speed": 10, "max_accel": 2.5, "max_climb_rate": 3, "max_descent_rate": 2,
         "max_curvature": 0.1, "endurance": 2000},
    ],
}

ZIGZAG = np.array(
    [[20, 20, 0], [30, 25, 30], [90, 60, 40], [192, 70, 45], [198, 230, 40], [205, 250, 38],
     [220, 300, 42], [300, 320, 40], [330, 330, 50]],
    dtype=np.float64,
)


def mission_dict() -> dict[str, object]:
    import copy

    return copy.deepcopy(MISSION)


def certified_path(world: World, a: FloatArray, b: FloatArray, margin: float) -> FloatArray:
    """A certified polyline a -> b: straight if clear, else through one or two detour waypoints."""
    if certify(world, np.array([a, b]), margin + 1.0).ok:
        return np.array([a, b])
    ring = [np.array([x, y, z]) for x in (60, 100, 200, 215, 290, 340) for y in (60, 75, 225, 300, 340)
            for z in (40.0,)]
    best: FloatArray | None = None
    for w in ring:
        cand = np.array([a, w, b])
        if certify(world, cand, margin + 1.0).ok and (best is None or path_length(cand) < path_length(best)):
            best = cand
    if best is None:
        for w1, w2 in itertools.permutations(ring, 2):
            cand = np.array([a, w1, w2, b])
            if certify(world, cand, margin + 1.0).ok and (best is None or path_length(cand) < path_length(best)):
                best = cand
    assert best is not None, f"no test path {a} -> {b}"
    return best


def path_length(p: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


