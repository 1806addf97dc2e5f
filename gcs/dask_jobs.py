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
from typing import TYPE_CHECKING

from planner.progress import Cancelled, Progress

if TYPE_CHECKING:
    from gcs.jobs import PlanFunction, PlanJob

_REPORT_EVERY_S = 0.1  # the remote task sends progress at most this often (and on every stage change)
_CHECK_EVERY_S = 0.25  # ... and looks at the cancel event at most this often
_POLL_S = 0.2  # the local side drains the progress queue this often
_CANCEL_GRACE_S = 5.0  # a cancelled task that does not stop within this is released at the scheduler


class _RemoteReporter:
    """The remote task's progress callback: throttled reports into the Dask queue, the cancel event checked."""

    def __init__(self, key: str) -> None:
        from distributed import Event, Queue

        self.queue = Queue(f"{key}-progress")  # type: ignore[no-untyped-call]
        self.cancel = Event(f"{key}-cancel")  # type: ignore[no-untyped-call]
        self.stage: str | None = None
        self.sent_at = 0.0
        self.checked_at = 0.0

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self.checked_at >= _CHECK_EVERY_S:
            self.checked_at = now
            if self.cancel.is_set():  # type: ignore[no-untyped-call]
                raise Cancelled("cancelled by request")
        if stage != self.stage or done >= total or now - self.sent_at >= _REPORT_EVERY_S:
            self.stage, self.sent_at = stage, now
            self.queue.put((stage, int(done), int(total)))  # type: ignore[no-untyped-call]


def _remote_plan(job: PlanJob, plan_fn: PlanFunction | None, key: str) -> str:
    """Runs on a Dask worker: the plan job of one mission, returning the plan JSON."""
    from gcs.jobs import run_plan

    return run_plan(job, plan_fn, _RemoteReporter(key))


def plan_on_dask(
    address: str, job: PlanJob, plan_fn: PlanFunction | None, progress: Progress, check: Callable[[], None]
) -> str:
    """Plan ``job`` as one task on the cluster at ``address``; returns the plan JSON.

    ``progress`` receives the task's reports; ``check`` is called while waiting and raises
    ``Cancelled`` when the job must stop (then the task is told, and released at the scheduler).
    ``job.path_db_dir`` must be reachable from the workers (a shared file system), or None.
    """
    from distributed import Client, Event, Queue

    key = f"plan-{uuid.uuid4().hex}"
    with Client(address, set_as_default=False, timeout=30) as client:  # type: ignore[no-untyped-call]
        queue = Queue(f"{key}-progress", client=client)  # type: ignore[no-untyped-call]
        cancel = Event(f"{key}-cancel", client=client)  # type: ignore[no-untyped-call]
        future = client.submit(_remote_plan, job, plan_fn, key, key=key, pure=False)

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
