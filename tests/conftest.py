"""Named fixture missions shared by the whole suite."""

from __future__ import annotations

import copy
from typing import Any

import pytest

TETRA = {
    "kind": "mesh",
    "id": "kiosk",
    "vertices": [[100, 600, 0], [160, 600, 0], [100, 660, 0], [100, 600, 60]],
    "faces": [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
}

SMALL_MISSION: dict[str, Any] = {
    "name": "small",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
    "bounds": {"min": [0, 0, 0], "max": [1000, 1000, 300]},
    "safety_margin": 5.0,
    "depot": {"position": [500, 500, 0]},
    "tasks": [
        {"id": "t1", "position": [100, 100, 50], "service_time": 10},
        {"id": "t2", "position": [900, 900, 60], "service_time": 0},
        {"id": "t3", "position": [200, 800, 30], "service_time": 20},
    ],
    "obstacles": [
        {"kind": "box", "id": "hall", "min": [300, 300, 0], "max": [400, 400, 100]},
        {"kind": "prism", "id": "block", "polygon": [[600, 100], [700, 100], [650, 200]], "z_min": 0, "z_max": 80},
        {"kind": "cylinder", "id": "mast", "center": [800, 400], "radius": 30, "z_min": 0, "z_max": 300},
        TETRA,
    ],
    "fleet": [
        {
            "id": "u1",
            "max_speed": 15,
            "max_accel": 4,
            "max_climb_rate": 5,
            "max_descent_rate": 3,
            "max_curvature": 0.1,
            "endurance": 1500,
            "autopilot": "px4",
        },
        {
            "id": "u2",
            "max_speed": 12,
            "max_accel": 3,
            "max_climb_rate": 4,
            "max_descent_rate": 3,
            "max_curvature": 0.15,
            "endurance": 1800,
            "autopilot": "ardupilot",
        },
    ],
    "objective": {"beta": 0.6},
    "planner": {"seed": 1},
}


@pytest.fixture
def small_mission() -> dict[str, Any]:
    """A valid mission with one obstacle of every kind; tests mutate their own copy."""
    return copy.deepcopy(SMALL_MISSION)
