"""One ``World`` per plan: validation builds it, the pipeline and every stage reuse it."""

from __future__ import annotations

import pickle
from typing import Any

import pytest

from planner.context import PlanContext
from planner.parallel import SerialExecutor
from planner.pipeline import plan_mission
from planner.scenarios import generate
from planner.validation import validate_mission
from planner.world import World
from planner.world import world as world_module


@pytest.fixture
def builds(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts ``World.from_geometry`` calls (every way of building a world goes through it)."""
    calls: list[int] = []
    original = World.from_geometry.__func__  # type: ignore[attr-defined]

    def counting(cls: type[World], *args: Any) -> World:
        calls.append(1)
        built: World = original(cls, *args)
        return built

    monkeypatch.setattr(World, "from_geometry", classmethod(counting))
    return calls


def test_validation_hands_the_plan_its_world(builds: list[int]) -> None:
    mission = generate("demo", 1)
    report = validate_mission(mission.model_dump(mode="json", by_alias=True))
    assert report.ok and report.world is not None
    assert len(builds) == 1
    assert report.world.fingerprint == World.from_mission(mission).fingerprint
    assert report.world.margin == mission.safety_margin
    builds.clear()
    plan = plan_mission(mission, context=PlanContext(world=report.world, executor=SerialExecutor()))
    assert builds == []  # stage 1, stage 3 and the repair rounds all used the validated world
    assert plan.uavs and all(u.legs for u in plan.uavs if u.tasks)


def test_without_a_world_the_pipeline_builds_exactly_one(builds: list[int]) -> None:
    plan_mission(generate("demo", 1), context=PlanContext(executor=SerialExecutor()))
    assert len(builds) == 1


def test_a_world_travels_to_a_worker_as_its_geometry_once() -> None:
    world = World.from_mission(generate("demo", 1))
    blob = pickle.dumps(world)
    world_module._REBUILT.clear()
    first, second = pickle.loads(blob), pickle.loads(blob)
    assert first is second  # rebuilt once per process, then reused for every chunk
    assert first.fingerprint == world.fingerprint and first.margin == world.margin
    assert first.obstacle_name(0) == world.obstacle_name(0)
