"""Stage 2: feasibility-aware balanced partition, route optimisation and exchange refinement.

Public API: ``solve_routes(instance, method, settings, seed, time_limit, progress) -> Routes``,
``evaluate_routes(instance, routes) -> ObjectiveValue`` and ``routing_method_names()``, the
registered methods. See docs/stage2-fleet.md.
"""

from planner.fleet.instance import InstanceError
from planner.fleet.methods import routing_method_names
from planner.fleet.objective import budget_violations, evaluate_routes
from planner.fleet.solve import METHODS, canonical_method, solve_routes

__all__ = [
    "METHODS",
    "InstanceError",
    "budget_violations",
    "canonical_method",
    "evaluate_routes",
    "routing_method_names",
    "solve_routes",
]
