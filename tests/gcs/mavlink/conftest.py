"""The link tests share the mock-fleet tests' fixtures: the example mission, a straight-leg plan, home."""

from tests.sitl_mocks.conftest import home, mission, plan

__all__ = ["home", "mission", "plan"]
