"""The obstacle world: exact clearance queries, Minkowski-inflated free space, certification."""

from planner.world.certify import Certification
from planner.world.world import Solid, World

__all__ = ["Certification", "Solid", "World"]
