"""The service's settings carry the deployment's PlannerSettings: the stage-2 and stage-3 method names a
deployment may choose are the planner's registries' (no list of names of the service's own)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from gcs.settings import ServiceSettings
from planner.fleet import routing_method_names
from planner.smoothing import smoothing_method_names


def test_every_registered_method_is_a_valid_deployment_choice() -> None:
    """Each registered routing and smoothing method is accepted by the service's settings."""
    for name in routing_method_names():
        s = ServiceSettings(planning={"planner": {"fleet": {"method": name}}})  # type: ignore[arg-type]
        assert s.planning.planner.fleet.method == name
    for name in smoothing_method_names():
        s = ServiceSettings(planning={"planner": {"smoothing": {"method": name}}})  # type: ignore[arg-type]
        assert s.planning.planner.smoothing.method == name


def test_an_unregistered_method_is_refused_naming_the_field() -> None:
    with pytest.raises(ValidationError) as info:
        ServiceSettings(planning={"planner": {"fleet": {"method": "no-such-method"}}})  # type: ignore[arg-type]
    assert "planning.planner.fleet.method" in str(info.value)


def test_the_deployment_settings_reach_the_plan_job() -> None:
    """The runner sends the deployment's PlannerSettings with every job, unmerged (plan_mission merges)."""
    from gcs.jobs import PlanRunner
    from planner.settings import PlannerSettings

    class NoStore:
        pass

    s = ServiceSettings(planning={"planner": {"paths": {"population": 12}}})  # type: ignore[arg-type]
    runner = PlanRunner(NoStore(), planner_settings=s.planning.planner)  # type: ignore[arg-type]
    job = runner._job('{"name": "m"}')
    assert job.settings_json is not None
    assert PlannerSettings.model_validate_json(job.settings_json) == s.planning.planner


def test_run_plan_passes_the_settings_to_plan_mission_unmerged() -> None:
    """run_plan (a planning process's body, and the Dask task's) hands plan_mission the deployment's
    settings as they are: the mission's own block is applied there, once."""
    from gcs.jobs import PlanJob, run_plan
    from planner.model import Mission, Plan
    from planner.settings import PlannerSettings
    from tests.support.plans import example_mission, example_plan

    mission = example_mission().model_copy(update={"planner": PlannerSettings.model_validate({"seed": 7})})
    deployment = PlannerSettings.model_validate({"paths": {"population": 12}})
    got: list[PlannerSettings | None] = []

    def plan_fn(m: Mission, settings: PlannerSettings | None = None, **_: object) -> Plan:
        got.append(settings)
        assert m.planner.seed == 7
        return example_plan(m)

    job = PlanJob(mission.model_dump_json(by_alias=True), deployment.model_dump_json(by_alias=True))
    Plan.model_validate_json(run_plan(job, plan_fn, lambda stage, done, total: None))  # type: ignore[arg-type]
    assert got == [deployment]  # not merged with the mission's seed: that is plan_mission's job
