"""The multi-UAV mission planner: a pure library, mission JSON in, a certified plan out.

The public API is re-exported here (``from planner import plan_mission, Mission, World``); the names
load on first use, so ``import planner.model`` stays light for callers that need only the contract.
The data walk from mission to vehicle is docs/architecture.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from planner.context import PlanContext
    from planner.fleet import evaluate_routes, routing_method_names, solve_routes
    from planner.model import UAV, FleetInstance, Leg, Mission, Plan, Routes, UavPlan
    from planner.parallel import Executor, ProcessPool, SerialExecutor, make_executor
    from planner.paths.matrix import build_pairwise_paths
    from planner.paths.types import PairwisePaths
    from planner.pipeline import plan_mission, uav_plans
    from planner.progress import Progress
    from planner.settings import PlannerSettings, merged
    from planner.smoothing import SmoothingResult, UavTrajectory, smooth_routes, smoothing_method_names
    from planner.validation import Limits, Problem, ValidationReport, parse_mission_text, validate_mission
    from planner.world import ClearanceWorld, World, certify

_WHERE = {
    "plan_mission": "planner.pipeline",
    "PlanContext": "planner.context",
    "uav_plans": "planner.pipeline",
    "Mission": "planner.model",
    "Plan": "planner.model",
    "UavPlan": "planner.model",
    "Leg": "planner.model",
    "UAV": "planner.model",
    "FleetInstance": "planner.model",
    "Routes": "planner.model",
    "PlannerSettings": "planner.settings",
    "merged": "planner.settings",
    "World": "planner.world",
    "ClearanceWorld": "planner.world",
    "certify": "planner.world",
    "validate_mission": "planner.validation",
    "parse_mission_text": "planner.validation",
    "ValidationReport": "planner.validation",
    "Problem": "planner.validation",
    "Limits": "planner.validation",
    "build_pairwise_paths": "planner.paths.matrix",
    "PairwisePaths": "planner.paths.types",
    "solve_routes": "planner.fleet",
    "evaluate_routes": "planner.fleet",
    "routing_method_names": "planner.fleet",
    "smooth_routes": "planner.smoothing",
    "SmoothingResult": "planner.smoothing",
    "UavTrajectory": "planner.smoothing",
    "smoothing_method_names": "planner.smoothing",
    "Executor": "planner.parallel",
    "ProcessPool": "planner.parallel",
    "SerialExecutor": "planner.parallel",
    "make_executor": "planner.parallel",
    "Progress": "planner.progress",
}

__all__ = [
    "UAV",
    "ClearanceWorld",
    "Executor",
    "FleetInstance",
    "Leg",
    "Limits",
    "Mission",
    "PairwisePaths",
    "Plan",
    "PlanContext",
    "PlannerSettings",
    "Problem",
    "ProcessPool",
    "Progress",
    "Routes",
    "SerialExecutor",
    "SmoothingResult",
    "UavPlan",
    "UavTrajectory",
    "ValidationReport",
    "World",
    "build_pairwise_paths",
    "certify",
    "evaluate_routes",
    "make_executor",
    "merged",
    "parse_mission_text",
    "plan_mission",
    "routing_method_names",
    "smooth_routes",
    "smoothing_method_names",
    "solve_routes",
    "uav_plans",
    "validate_mission",
]


def __getattr__(name: str) -> Any:
    """Load a public name from its module on first use (PEP 562)."""
    if name not in _WHERE:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
