"""The planner's public API (like httpx's tests/test_exported_members): every name in ``__all__``
is importable from ``planner``, comes from the planner itself, and the set is the documented one."""

from __future__ import annotations

import subprocess
import sys

import planner

EXPECTED = {
    "plan_mission", "PlanContext", "Mission", "Plan", "UavPlan", "Leg", "UAV", "FleetInstance", "Routes",
    "PlannerSettings",
    "merged", "World", "ClearanceWorld", "certify", "validate_mission", "parse_mission_text", "ValidationReport",
    "Problem", "Limits", "build_pairwise_paths", "PairwisePaths", "solve_routes", "evaluate_routes",
    "routing_method_names", "smooth_routes", "SmoothingResult", "UavTrajectory", "uav_plans", "smoothing_method_names",
    "Executor",
    "ProcessPool", "SerialExecutor", "make_executor", "Progress",
}


def test_all_exports_are_the_public_api() -> None:
    assert set(planner.__all__) == EXPECTED
    assert len(planner.__all__) == len(EXPECTED)


def test_every_exported_member_resolves_to_the_planner() -> None:
    for name in planner.__all__:
        member = getattr(planner, name)
        module = getattr(member, "__module__", "") or ""
        assert module.startswith("planner."), f"planner.{name} comes from {module!r}"
        assert name in dir(planner)


def test_an_unknown_name_is_an_attribute_error() -> None:
    try:
        planner.not_a_member  # type: ignore[attr-defined]  # noqa: B018
    except AttributeError as exc:
        assert "not_a_member" in str(exc)
    else:
        raise AssertionError("planner.not_a_member should not exist")


def test_the_method_names_are_the_registries() -> None:
    from planner.fleet.methods import ROUTING_METHODS
    from planner.smoothing.methods import SMOOTHERS

    assert planner.routing_method_names() == tuple(ROUTING_METHODS)
    assert planner.smoothing_method_names() == tuple(SMOOTHERS)
    assert "default" in planner.routing_method_names() and "adaptive" in planner.smoothing_method_names()


def test_importing_the_contract_stays_light() -> None:
    """``import planner.model`` (what the mocks and the wire need) loads no stage of the pipeline."""
    code = "import sys, planner.model; print(any(m.startswith(('planner.fleet', 'pyvrp', 'fcl')) for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
