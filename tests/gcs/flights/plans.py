"""The short two-UAV plan the flight tests fly, and a planner stand-in that returns it (light to import)."""

from __future__ import annotations

from typing import Any

from planner.model import Mission, Plan
from tests.support.plans import example_mission, straight_plan


def short_mission_and_plan() -> tuple[Mission, Plan]:
    """The example mission's depot with two nearby tasks and one building well off the routes; straight legs at 8 m.

    (The building also keeps planner.replan off a world without obstacles, whose clearance is infinite.)
    """
    mission = example_mission()
    dx, dy, _ = mission.depot.position
    far = {"kind": "box", "min": [dx + 150, dy - 150, 0.0], "max": [dx + 170, dy - 130, 30.0]}
    short = Mission.model_validate({**mission.model_dump(by_alias=True), "obstacles": [far], "tasks": [
        {"id": "near-east", "position": [dx + 45, dy + 10, 18.0], "service_time": 2.0},
        {"id": "near-north", "position": [dx - 15, dy + 40, 12.0], "service_time": 1.0}]})
    return short, straight_plan(short, {"uav1": ["near-east"], "uav2": ["near-north"]}, cruise_altitude=8.0)


def short_plan_fn(mission: Mission, *args: Any, **kwargs: Any) -> Plan:
    """The planner stand-in (runs in the service's planning process): the short plan, whatever is asked."""
    return short_mission_and_plan()[1]
