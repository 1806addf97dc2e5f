"""The obstacle world: exact clearance queries, Minkowski-inflated free space, certification.

``World.from_geometry(bounds, margin, obstacles)`` builds it (once per plan); the stages read it
through the one ``ClearanceWorld`` protocol; ``certify(world, polyline)`` is the exact check.
"""

from planner.world.certify import Certification, certify, certify_many
from planner.world.protocol import ClearanceWorld
from planner.world.scene import FclScene
from planner.world.world import Solid, World

__all__ = ["Certification", "ClearanceWorld", "FclScene", "Solid", "World", "certify", "certify_many"]
