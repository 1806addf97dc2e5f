"""Shared fixtures: the example mission, a hand-made straight-leg plan, the depot's geodetic home."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.mavlink.geodesy import LocalFrame
from planner.model import Mission, Plan
from sitl_mocks.plans import straight_plan

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def mission() -> Mission:
    return Mission.model_validate_json((ROOT / "configs/missions/example.json").read_text())


@pytest.fixture(scope="session")
def plan(mission: Mission) -> Plan:
    return straight_plan(mission, {"uav1": ["t01", "t06", "t04"], "uav2": ["t03", "t05", "t02"]},
                         cruise_altitude=30.0)


@pytest.fixture(scope="session")
def home(mission: Mission) -> tuple[float, float, float]:
    g = LocalFrame.of(mission.origin).to_geodetic(np.asarray(mission.depot.position))
    return float(g[0]), float(g[1]), mission.origin.alt + mission.depot.position[2]
