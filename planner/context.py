"""PlanContext: what one plan runs with besides its mission and settings, passed down as one value."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from planner.model import Mission
    from planner.parallel import Executor
    from planner.paths.pathdb import PathStore
    from planner.world.world import World


@dataclass(frozen=True)
class PlanContext:
    """The mission's ``World`` (built once, by validation or here), the path store kept across runs and
    the executor stage 1 fans out on; frozen, so every stage sees the same ones.

    ``None`` fields: the world is built from the mission, no store is kept, and stage 1 runs on a local
    process pool of ``paths.workers``.
    """

    world: World | None = None
    store: PathStore | None = None
    executor: Executor | None = None

    def world_of(self, mission: Mission) -> World:
        """The mission's world: the given one, else built from the mission (the one place a plan builds it)."""
        if self.world is not None:
            return self.world
        from planner.world.world import World

        return World.from_mission(mission)

    def with_world(self, mission: Mission) -> PlanContext:
        """This context carrying the mission's world, so every stage after reuses the one built here."""
        return self if self.world is not None else replace(self, world=self.world_of(mission))
