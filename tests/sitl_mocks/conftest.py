"""Shared fixtures: the example mission, a hand-made straight-leg plan, the depot's geodetic home."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.model import Mission, Plan
from tests.support.plans import home_of, straight_plan

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def mission() -> Mission:
    return Mission.model_validate_json((ROOT / "configs/missions/example.json").read_text())


@pytest.fixture(scope="session")
def plan(mission: Mission) -> Plan:
    return straight_plan(mission, {"uav1": ["t01", "t06", "t04"], "uav2": ["t03", "t05", "t02"]},
                         cruise_altitude=30.0)


@pytest.fixture(scope="session")
def home(mission: Mission) -> tuple[float, float, float]:
    return home_of(mission)
