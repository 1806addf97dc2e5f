"""A whole planning job on a Dask cluster: submitted to the scheduler as one task, its progress sent back
through a Dask queue, a cancel delivered through a Dask event that the task's progress callback checks.

The service's planning process (``gcs.jobs``) still owns the job: it holds the lease, relays progress to
the job row and stops the remote task when the job is cancelled or the service is gone. Dask cannot
interrupt a running task, so a cancel takes effect at the task's next progress report (as in-process);
a task not yet started is cancelled at the scheduler.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from planner.model import Mission
from planner.progress import Cancelled, Progress

_REPORT_EVERY_S = 0.1  # the remote task sends progress at most this often (and on every stage change)
_CHECK_EVERY_S = 0.25  # ... and looks at the cancel event at most this often
_POLL_S = 0.2  # the local side drains the progress queue this often
_CANCEL_GRACE_S = 5.0  # a cancelled task that does not stop within this is released at the scheduler


def _remote_plan(mission_json: str, plan_fn: Any, key: str, path_db_dir: str | None, stage1_workers: int) -> str:
    """Runs on a Dask worker: the plan job of one mission, returning the plan JSON."""
    from distributed import Event, Queue

    from gcs.jobs import default_plan_function, open_path_store
    from planner.parallel import make_executor

    queue = Queue(f"{key}-progress")  # type: ignore[no-untyped-call]
    cancel = Event(f"{key}-cancel")  # type: ignore[no-untyped-call]
    last: dict[str, Any] = {"stage": None, "at": 0.0, "checked": 0.0}

    def progress(stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        if now - last["checked"] >= _CHECK_EVERY_S:
            last["checked"] = now
            if cancel.is_set():  # type: ignore[no-untyped-call]
                raise Cancelled("cancelled by request")
        if stage != last["stage"] or done >= total or now - last["at"] >= _REPORT_EVERY_S:
            last["stage"], last["at"] = stage, now
            queue.put((stage, int(done), int(total)))  # type: ignore[no-untyped-call]

    mission = Mission.model_validate_json(mission_json)
    store = open_path_store(Path(path_db_dir) if path_db_dir else None)
    fn = plan_fn or default_plan_function()
    try:
        plan = fn(mission, settings=None, progress=progress, path_store=store, executor=make_executor(stage1_workers))
    finally:
        if store is not None:
            store.close()
    return str(plan.model_dump_json(by_alias=True))


def plan_on_dask(
    address: str, mission_json: str, plan_fn: Any, progress: Progress, check: Callable[[], None],
    path_db_dir: str | None, stage1_workers: int,
) -> str:
    """Plan ``mission_json`` as one task on the cluster at ``address``; returns the plan JSON.

    ``progress`` receives the task's reports; ``check`` is called while waiting and raises
    ``Cancelled`` when the job must stop (then the task is told, and released at the scheduler).
    ``path_db_dir`` must be reachable from the workers (a shared file system), or None.
    """
    from distributed import Client, Event, Queue

    key = f"plan-{uuid.uuid4().hex}"
    with Client(address, set_as_default=False, timeout=30) as client:  # type: ignore[no-untyped-call]
        queue = Queue(f"{key}-progress", client=client)  # type: ignore[no-untyped-call]
        cancel = Event(f"{key}-cancel", client=client)  # type: ignore[no-untyped-call]
        future = client.submit(_remote_plan, mission_json, plan_fn, key, path_db_dir, stage1_workers,
                               key=key, pure=False)

        def relay() -> None:
            for stage, done, total in queue.get(batch=True):  # type: ignore[no-untyped-call]
                progress(stage, done, total)

        try:
            while not future.done():
                check()
                relay()
                time.sleep(_POLL_S)
            relay()
            return str(future.result())
        except Cancelled:
            cancel.set()  # type: ignore[no-untyped-call]
            deadline = time.monotonic() + _CANCEL_GRACE_S
            while not future.done() and time.monotonic() < deadline:
                time.sleep(_POLL_S)
            future.cancel()
            raise
        finally:
            cancel.clear()  # type: ignore[no-untyped-call]
            queue.close()  # type: ignore[no-untyped-call]
