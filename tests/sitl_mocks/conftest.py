"""Shared fixtures: the example mission, its straight-leg plan, the depot's geodetic home (tests.support.plans)."""

from __future__ import annotations

import pytest

from planner.model import Mission, Plan
from tests.support.plans import example_mission, example_plan, home_of


@pytest.fixture(scope="session")
def mission() -> Mission:
    return example_mission()


@pytest.fixture(scope="session")
def plan(mission: Mission) -> Plan:
    return example_plan(mission)


@pytest.fixture(scope="session")
def home(mission: Mission) -> tuple[float, float, float]:
    return home_of(mission)
