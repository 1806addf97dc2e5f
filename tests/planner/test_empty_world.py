"""A mission with no obstacles at all: open country is a real use, and JSON has no infinity."""

from __future__ import annotations

import json

from planner.model import NO_OBSTACLE_CLEARANCE, Mission, Plan
from planner.pipeline import plan_mission
from planner.scenarios import generate


def test_a_mission_without_obstacles_is_planned_and_its_plan_is_json() -> None:
    mission = generate("demo", 1).model_copy(update={"obstacles": []})
    plan = plan_mission(Mission.model_validate(mission.model_dump(mode="json", by_alias=True)))
    legs = [leg for u in plan.uavs for leg in u.legs]
    assert legs and all(leg.min_clearance == NO_OBSTACLE_CLEARANCE for leg in legs)
    again = Plan.model_validate(json.loads(plan.model_dump_json(by_alias=True)))
    assert again.uavs == plan.uavs
