"""Stage 2: feasibility-aware balanced partition, route optimisation and exchange refinement.

Public API: ``solve_routes(instance, method, settings, seed, time_limit, progress) -> Routes`` and
``evaluate_routes(instance, routes) -> ObjectiveValue``. See docs/stage2-fleet.md.
"""

from planner.fleet.instance import InstanceError
from planner.fleet.objective import budget_violations, evaluate_routes
from planner.fleet.solve import METHODS, canonical_method, solve_routes

__all__ = ["METHODS", "InstanceError", "budget_violations", "canonical_method", "evaluate_routes", "solve_routes"]
