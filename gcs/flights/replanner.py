"""A flight's re-planner: ``planner.replan`` in a process of its own, started and warmed with the flight.

In the service's process the re-plan's Python competes for the interpreter lock with every link's reader
thread and the monitor (bench.flights, paper-60-6 at 10x: 64 s wall for 4 s of the re-plan's CPU); in a
process of its own it has its time-slices to itself, and its imports are done before a vehicle drops out.
Until the worker is warm, and if it dies (logged), the re-plan is made in the service's process.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections.abc import Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

from planner.model import Mission, Plan

if TYPE_CHECKING:
    from planner.replan import Replan, ReplanOptions, VehicleState

log = logging.getLogger("gcs.flights")


def _warm() -> None:
    """The planner's imports (numpy, scipy, the collision library), paid at the flight's start."""
    import gcs.pathdb  # noqa: F401
    import planner.replan  # noqa: F401


def replan_here(mission: Mission, plan: Plan, states: Mapping[str, VehicleState], dropped: set[str],
                path_dir: str | None, options: ReplanOptions | None = None) -> tuple[Replan, float]:
    """The re-plan with the flight's path database (warm: the plan's pairs are in it), and its CPU seconds
    (of the thread it runs on: the worker's, or the flight's re-plan thread)."""
    from gcs.pathdb import open_path_store
    from planner.replan import replan

    c0 = time.thread_time()
    store = open_path_store(path_dir) if path_dir else None
    out = replan(mission, plan, states, dropped, path_store=store, options=options)
    return out, time.thread_time() - c0


class Replanner:
    """One worker process for one flight's re-plans (``close`` it with the flight)."""

    def __init__(self) -> None:
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        self._warm: Future[None] = self._pool.submit(_warm)

    def replan(self, mission: Mission, plan: Plan, states: Mapping[str, VehicleState], dropped: set[str],
               path_dir: str | None, options: ReplanOptions | None = None) -> tuple[Replan, float]:
        """(the re-plan, its CPU seconds): in the worker once it is warm, before that here (never waiting for it)."""
        if not self._warm.done():
            return replan_here(mission, plan, states, dropped, path_dir, options)
        try:
            return self._pool.submit(replan_here, mission, plan, dict(states), set(dropped), path_dir,
                                     options).result()
        except BrokenProcessPool as exc:
            log.warning("re-plan worker died (%s): re-planning in the service's process", exc)
            return replan_here(mission, plan, states, dropped, path_dir, options)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
