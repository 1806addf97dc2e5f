"""Background work of the service: planning jobs in worker processes, uploads in worker threads.

Planning is CPU-bound, so each plan runs in its own process (a forkserver child: the event loop and
its threads are never forked) and at most ``plan_workers`` run at once. The database is the queue:
the runner claims the oldest queued job under a lease (several replicas may share the database: each
job is claimed by one), renews its leases on a heartbeat, streams the child's progress into the job row,
stores the plan, and takes over jobs whose lease ran out (a replica that died) or, on start, whose
holder on this host is gone (a crash): they are resumed or failed 'interrupted'. With a Dask scheduler
configured the whole plan runs on that cluster (``gcs.dask_jobs``). Uploads are I/O-bound and run in a
thread pool, each held under a lease too; each vehicle's state is written as it changes.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import re
import signal
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from gcs.replica import lost_leases, new_owner_id
from gcs.store import Store, VehicleState
from planner.context import PlanContext
from planner.model import Mission, Plan
from planner.parallel import make_executor
from planner.progress import Cancelled, Progress
from planner.settings import PlannerSettings

if TYPE_CHECKING:
    from gcs.mavlink.upload import UploadResult, VehicleLink

log = logging.getLogger("gcs.jobs")

_CANCEL_GRACE_S = 5.0  # a child that ignores a cancel this long is terminated
_PROGRESS_EVERY_S = 0.2  # progress rows are written at most this often per job (and on stage change)


class PlanFunction(Protocol):
    """The shape of ``planner.pipeline.plan_mission``; tests of the job machinery may inject another."""

    def __call__(
        self,
        mission: Mission,
        settings: PlannerSettings | None = ...,
        progress: Progress = ...,
        context: PlanContext | None = ...,
    ) -> Plan: ...


class Observer(Protocol):
    """Where finished work is reported (the Prometheus metrics of the API)."""

    def stage_finished(self, stage: str, seconds: float) -> None: ...

    def job_finished(self, state: str) -> None: ...

    def upload_finished(self, result: str) -> None: ...


class _NoObserver:
    def stage_finished(self, stage: str, seconds: float) -> None:
        pass

    def job_finished(self, state: str) -> None:
        pass

    def upload_finished(self, result: str) -> None:
        pass


class QueueFull(Exception):
    """The planning queue holds ``queue_limit`` jobs; the client should retry later (429)."""


class NotRunning(Exception):
    """The runner is stopped or stopping (503)."""


def default_plan_function() -> PlanFunction:
    from planner.pipeline import plan_mission

    fn: PlanFunction = plan_mission
    return fn


def stage_number(stage: str, seen: list[str]) -> int:
    """'stage2' and 'stage2-search' -> 2; other stage names are numbered in the order they first appear."""
    m = re.match(r"stage(\d+)", stage)
    if m:
        return int(m.group(1))
    if stage not in seen:
        seen.append(stage)
    return seen.index(stage) + 1


@dataclass(frozen=True)
class PlanJob:
    """One plan to make, as it crosses into a planning process or a Dask worker (plain, picklable values)."""

    mission_json: str
    settings_json: str | None = None  # the deployment's PlannerSettings (None: the planner's defaults)
    path_db_dir: str | None = None  # the shared stage-1 path database (None: none)
    stage1_workers: int = 1


def run_plan(job: PlanJob, plan_fn: PlanFunction | None, progress: Progress) -> str:
    """Make one plan where this runs (a planning process, a Dask worker): the Plan JSON.

    The deployment's settings go to ``plan_mission`` unmerged: it applies the mission's own block once.
    """
    from gcs.pathdb import open_path_store

    mission = Mission.model_validate_json(job.mission_json)
    settings = PlannerSettings.model_validate_json(job.settings_json) if job.settings_json else None
    store = open_path_store(job.path_db_dir) if job.path_db_dir else None
    fn = plan_fn or default_plan_function()
    try:
        context = PlanContext(store=store, executor=make_executor(job.stage1_workers))
        plan = fn(mission, settings=settings, progress=progress, context=context)
    finally:
        if store is not None:
            store.close()
    return plan.model_dump_json(by_alias=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _ChildReporter:
    """A planning process's progress callback: throttled reports to the parent, cancel and orphan checks."""

    def __init__(self, conn: Connection, parent_pid: int) -> None:
        self.conn, self.parent_pid = conn, parent_pid
        self.stage: str | None = None
        self.sent_at = 0.0
        self.alive_at = 0.0

    def check(self) -> None:
        """Raise Cancelled when the job was cancelled or the service that started it is gone."""
        now = time.monotonic()
        if now - self.alive_at > 0.5:
            self.alive_at = now
            if not _alive(self.parent_pid):  # the service was killed: nobody will read this plan
                raise Cancelled("the service that started this plan is gone")
        if self.conn.poll() and self.conn.recv() == "cancel":
            raise Cancelled("cancelled by request")

    def progress(self, stage: str, done: int, total: int) -> None:
        self.check()
        now = time.monotonic()
        if stage != self.stage or done >= total or now - self.sent_at >= _PROGRESS_EVERY_S / 2:
            self.stage, self.sent_at = stage, now
            self.conn.send(("progress", stage, int(done), int(total)))


def _lower_priority(nice: int, idle_class: bool) -> None:
    """Planning gets only the CPU the API does not want (its stage-1 worker processes inherit this)."""
    if idle_class and hasattr(os, "SCHED_IDLE"):
        # a waking API thread preempts a SCHED_IDLE process at once (with a nice level it may wait out a slice)
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    elif nice:
        os.nice(nice)


def _plan_in_child(
    conn: Connection,
    job: PlanJob,
    plan_fn: PlanFunction | None,
    parent_pid: int,
    nice: int = 0,
    idle_class: bool = False,
    dask_scheduler: str | None = None,
) -> None:
    """Entry point of a planning process: plan, then send ('done', plan_json) or why it did not."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the service's; it cancels us
    _lower_priority(nice, idle_class)
    reporter = _ChildReporter(conn, parent_pid)
    try:
        if dask_scheduler:
            from gcs.dask_jobs import plan_on_dask

            conn.send(("done", plan_on_dask(dask_scheduler, job, plan_fn, reporter.progress, reporter.check)))
        else:
            conn.send(("done", run_plan(job, plan_fn, reporter.progress)))
    except Cancelled as exc:
        conn.send(("cancelled", str(exc) or "cancelled by request"))
    except Exception as exc:
        log.debug("plan failed: %s", traceback.format_exc())
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


@dataclass
class _Running:
    job_id: str
    mission_id: str
    process: BaseProcess
    conn: Connection
    stage: str | None = None
    stage_index: int = 0
    done: int = 0
    total: int = 0
    stage_started: float = field(default_factory=time.monotonic)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    seen: list[str] = field(default_factory=list)
    written_at: float = 0.0
    cancel_sent_at: float | None = None
    result: tuple[str, str] | None = None  # (how it ended: done / failed / cancelled, plan JSON or reason)


class PlanRunner:
    """Runs queued planning jobs, ``workers`` at a time, each in its own process."""

    def __init__(
        self,
        store: Store,
        plan_fn: PlanFunction | None = None,
        *,
        workers: int = 2,
        queue_limit: int = 64,
        path_db_dir: Path | None = None,
        stage1_workers: int = 1,
        resume_interrupted: bool = True,
        max_attempts: int = 3,
        observer: Observer | None = None,
        nice: int = 10,
        idle_class: bool = False,
        lease_seconds: float = 30.0,
        heartbeat_seconds: float = 5.0,
        dask_scheduler: str | None = None,
        owner: str | None = None,
        planner_settings: PlannerSettings | None = None,
    ) -> None:
        self.store = store
        # the deployment's planner settings, sent to every plan as JSON (each mission's block applies on top)
        self.settings_json = planner_settings.model_dump_json(by_alias=True) if planner_settings else None
        self.owner = owner or new_owner_id()  # written into the lease of every job this runner claims
        self.lease_seconds = lease_seconds
        self.heartbeat_seconds = heartbeat_seconds
        self.dask_scheduler = dask_scheduler
        self._held: set[str] = set()  # jobs claimed and not yet ended: the heartbeat renews their leases
        self._lost: set[str] = set()  # jobs whose lease another replica took over: the loop stops them
        self._cancels_read_at = 0.0
        self.nice = nice
        self.idle_class = idle_class
        self.plan_fn = plan_fn  # None: planner.pipeline.plan_mission, imported in the child
        self.workers = workers
        self.queue_limit = queue_limit
        self.path_db_dir = path_db_dir
        self.stage1_workers = stage1_workers
        self.resume_interrupted = resume_interrupted
        self.max_attempts = max_attempts
        self.observer: Observer = observer or _NoObserver()
        self._ctx = mp.get_context("forkserver")
        self._ctx.set_forkserver_preload(["planner.model", "planner.pipeline", "numpy", "scipy"])
        self._running: dict[str, _Running] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._beat: threading.Thread | None = None

    def _job(self, mission_json: str) -> PlanJob:
        return PlanJob(mission_json, self.settings_json, str(self.path_db_dir) if self.path_db_dir else None,
                       self.stage1_workers)

    # -- life cycle -------------------------------------------------------------------------------

    def start(self) -> tuple[int, int]:
        """Recover what a crash left behind, then start dispatching; returns (resumed, failed)."""
        recovered = self.store.recover_interrupted(self.resume_interrupted, self.max_attempts)
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="plan-runner", daemon=True)
        self._thread.start()
        # its own thread: starting a planning process (the forkserver's first start loads numpy and the
        # planner) or a slow query in the loop must not let a lease run out
        self._beat = threading.Thread(target=self._beat_loop, name="plan-leases", daemon=True)
        self._beat.start()
        return recovered

    def stop(self, timeout: float = 10.0) -> None:
        """Stop dispatching; running plans are stopped and queued again (not counted as an attempt)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._beat is not None:
            self._beat.join(timeout)
        with self._lock:
            running = list(self._running.values())
            self._running.clear()
            self._held.clear()
        for r in running:
            if r.process.is_alive():
                r.process.terminate()
            r.process.join(2.0)
            if r.process.is_alive():
                r.process.kill()
        try:
            self.store.requeue([r.job_id for r in running], owner=self.owner)
        except Exception:  # the next start recovers them anyway
            log.exception("could not re-queue running plans at shutdown")

    @property
    def accepting(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    # -- requests ----------------------------------------------------------------------------------

    def check_capacity(self) -> None:
        """Raise QueueFull / NotRunning when a new plan cannot be accepted now."""
        if not self.accepting:
            raise NotRunning("the planning service is not running")
        if self.store.count_jobs(["queued"]) >= self.queue_limit:
            raise QueueFull(f"the planning queue is full ({self.queue_limit} missions waiting)")

    def notify(self) -> None:
        """A job was queued: look for work now instead of at the next tick."""
        self._wake.set()

    def cancel(self, mission_id: str) -> None:
        """Ask a running plan of ``mission_id`` to stop (the row is flagged by the store)."""
        with self._lock:
            for r in self._running.values():
                if r.mission_id == mission_id and r.cancel_sent_at is None:
                    self._send_cancel(r)
        self._wake.set()

    def running_jobs(self) -> int:
        with self._lock:
            return len(self._running)

    # -- the loop ------------------------------------------------------------------------------------

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._drop_lost()
                self._dispatch()
                self._pump(timeout=0.1)
                self._check_cancels()
            except Exception:  # the loop must outlive a database hiccup
                log.exception("plan runner iteration failed")
                time.sleep(0.5)
            if not self._running:
                self._wake.wait(0.25)
                self._wake.clear()

    def _beat_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.heartbeat_seconds):
            started = time.monotonic()
            try:
                self._heartbeat()
            except Exception:  # the next beat tries again; the lease outlasts a few misses
                log.exception("lease heartbeat failed")
            took = time.monotonic() - started
            if max(started - last - self.heartbeat_seconds, took) > self.lease_seconds / 4:  # a quarter gone
                log.warning("lease heartbeat late: %.2f s since the last one, this one took %.2f s (lease %.1f s)",
                            started - last, took, self.lease_seconds)
            last = started

    def _heartbeat(self) -> None:
        """Renew the leases of our running plans, note those another replica took over, take over expired ones."""
        with self._lock:
            held = list(self._held)
        if held:
            kept = self.store.renew_job_leases(self.owner, held, self.lease_seconds)
            with self._lock:
                gone = (set(held) - kept) & self._held
                self._lost |= gone
                self._held -= gone
            if gone:
                self._wake.set()
        resumed, failed = self.store.reclaim_expired(self.resume_interrupted, self.max_attempts)
        if resumed or failed:
            log.warning("took over expired leases: %d plans re-queued, %d failed 'interrupted'", resumed, failed)
            self._wake.set()

    def _drop_lost(self) -> None:
        with self._lock:
            lost = [self._running[j] for j in self._lost if j in self._running]
            self._lost -= {r.job_id for r in lost}  # one claimed but not yet started is dropped once it is
        for run in lost:
            if run.result is None:
                self._lose(run)

    def _release(self, job_id: str) -> None:
        with self._lock:
            self._held.discard(job_id)
            self._lost.discard(job_id)

    def _lose(self, run: _Running) -> None:
        """Our lease on this job ended (we were cut off from the database too long): stop, write nothing."""
        log.warning("lost the lease on job %s (mission %s): another replica took it over", run.job_id,
                    run.mission_id)
        run.process.terminate()
        run.process.join(2.0)
        if run.process.is_alive():
            run.process.kill()
        run.conn.close()
        with self._lock:
            self._running.pop(run.job_id, None)
        self._release(run.job_id)

    def _dispatch(self) -> None:
        while len(self._running) < self.workers and not self._stop.is_set():
            job = self.store.claim_next_job(self.owner, self.lease_seconds)
            if job is None:
                return
            with self._lock:
                self._held.add(job.id)
            mission = self.store.get_mission(job.mission_id)
            if mission is None:  # deleted under us
                self._release(job.id)
                continue
            parent, child = self._ctx.Pipe(duplex=True)
            proc = self._ctx.Process(
                target=_plan_in_child,
                args=(
                    child, self._job(mission.body), self.plan_fn, os.getpid(), self.nice, self.idle_class,
                    self.dask_scheduler,
                ),
                name=f"plan-{job.mission_id[:8]}",
            )
            try:
                proc.start()
            except Exception as exc:
                self.store.finish_job(job.id, "failed", f"could not start a planning process: {exc}",
                                      owner=self.owner)
                self.observer.job_finished("failed")
                self._release(job.id)
                continue
            finally:
                child.close()
            run = _Running(job.id, job.mission_id, proc, parent)
            with self._lock:
                self._running[job.id] = run
            if job.cancel_requested:
                self._send_cancel(run)
            log.info("planning mission %s (job %s, attempt %d)", job.mission_id, job.id, job.attempts)

    def _pump(self, timeout: float) -> None:
        with self._lock:
            runs = list(self._running.values())
        if not runs:
            return
        by_conn: dict[Connection | int, _Running] = {r.conn: r for r in runs}
        by_sentinel: dict[Connection | int, _Running] = {r.process.sentinel: r for r in runs}
        for ready in wait([*by_conn, *by_sentinel], timeout=timeout):
            if ready in by_conn:
                run = by_conn[ready]
                try:
                    while run.conn.poll():
                        self._on_message(run, run.conn.recv())
                except (EOFError, OSError):
                    pass
        now = time.monotonic()
        for run in runs:
            if run.result is None and not run.process.is_alive():
                try:  # the last message may have landed after the liveness check
                    while run.conn.poll():
                        self._on_message(run, run.conn.recv())
                except (EOFError, OSError):
                    pass
            if run.result is not None or not run.process.is_alive():
                self._finish(run)
            elif run.cancel_sent_at is not None and now - run.cancel_sent_at > _CANCEL_GRACE_S:
                run.process.terminate()
                run.result = ("cancelled", "cancelled by request (planning process terminated)")

    def _on_message(self, run: _Running, msg: tuple[str, str] | tuple[str, str, int, int]) -> None:
        if len(msg) == 2:
            run.result = msg
            return
        _, stage, done, total = msg
        now = time.monotonic()
        changed = stage != run.stage
        if changed:
            if run.stage is not None:
                self._close_stage(run, now)
            run.stage, run.stage_index, run.stage_started = stage, stage_number(stage, run.seen), now
        run.done, run.total = done, total
        if changed or done >= total or now - run.written_at >= _PROGRESS_EVERY_S:
            run.written_at = now
            self.store.update_progress(run.job_id, stage, run.stage_index, done, total, run.stage_seconds,
                                       owner=self.owner)

    def _close_stage(self, run: _Running, now: float) -> None:
        assert run.stage is not None
        secs = now - run.stage_started
        run.stage_seconds[run.stage] = round(run.stage_seconds.get(run.stage, 0.0) + secs, 4)
        self.observer.stage_finished(run.stage, secs)

    def _finish(self, run: _Running) -> None:
        run.process.join(1.0)
        if run.stage is not None:
            self._close_stage(run, time.monotonic())
        result = run.result
        if result is None:
            code = run.process.exitcode
            state, reason, body = "failed", f"planning process died (exit code {code})", None
        elif result[0] == "done":
            state, reason, body = "done", None, str(result[1])
        else:
            state, reason, body = str(result[0]), str(result[1]), None
        if self.store.finish_job(run.job_id, state, reason, body, run.stage_seconds, owner=self.owner):
            self.observer.job_finished(state)
        run.conn.close()
        with self._lock:
            self._running.pop(run.job_id, None)
        self._release(run.job_id)
        log.info("mission %s: %s%s", run.mission_id, state, f" ({reason})" if reason else "")

    def _check_cancels(self) -> None:
        """Look for cancel flags (set by whichever replica took the DELETE): one query, at most every 0.2 s."""
        now = time.monotonic()
        if now - self._cancels_read_at < _PROGRESS_EVERY_S:
            return
        self._cancels_read_at = now
        with self._lock:
            runs = [r for r in self._running.values() if r.cancel_sent_at is None]
        if not runs:
            return
        flagged = self.store.cancels_requested([r.job_id for r in runs])
        for r in runs:
            if r.job_id in flagged:
                self._send_cancel(r)

    def _send_cancel(self, run: _Running) -> None:
        run.cancel_sent_at = time.monotonic()
        with contextlib.suppress(OSError):
            run.conn.send("cancel")


# ----------------------------------------------------------------------------------------------
# Uploads


VehicleLinks = Mapping[str, "VehicleLink"]
"""UAV id -> the link to open (``gcs.mavlink.upload.VehicleLink``: the request resolved, keys looked up)."""

UploadFunction = Callable[[Plan, Mission, VehicleLinks, Callable[[str, VehicleState], None]],
                          Mapping[str, VehicleState]]


class UploadRunner:
    """Runs uploads in a thread pool; ``upload_fn`` uploads every vehicle and verifies it by download."""

    def __init__(self, store: Store, upload_fn: UploadFunction, *, workers: int = 4,
                 observer: Observer | None = None, cancel: threading.Event | None = None,
                 lease_seconds: float = 30.0, heartbeat_seconds: float = 5.0, owner: str | None = None) -> None:
        self.store = store
        self.upload_fn = upload_fn
        self.observer: Observer = observer or _NoObserver()
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="upload")
        self.cancel = cancel or threading.Event()
        self.owner = owner or new_owner_id()  # uploads are stored held by it (Store.add_upload's owner)
        self.lease_seconds = lease_seconds
        self.heartbeat_seconds = heartbeat_seconds
        self._active: set[str] = set()
        self._active_lock = threading.Lock()
        self._halt = threading.Event()
        self._beat = threading.Thread(target=self._renew_loop, name="upload-leases", daemon=True)
        self._beat.start()

    def submit(self, upload_id: str, plan: Plan, mission: Mission, vehicles: VehicleLinks) -> None:
        """Run a stored upload (added with ``owner=self.owner``) in the pool; its lease is renewed until it ends."""
        with self._active_lock:
            self._active.add(upload_id)
        self._pool.submit(self._run, upload_id, plan, mission, vehicles)

    def stop(self) -> None:
        """Stop taking uploads; running ones are cancelled through ``cancel`` (given to the upload function)."""
        self.cancel.set()
        self._halt.set()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _renew_loop(self) -> None:
        while not self._halt.wait(self.heartbeat_seconds):
            with self._active_lock:
                ids = list(self._active)
            lost = lost_leases(lambda held: self.store.renew_upload_leases(self.owner, held, self.lease_seconds),
                               ids, log, "could not renew upload leases")
            for uid in lost:
                log.warning("upload %s is no longer held by this replica (lease taken over); its writes stop", uid)
                with self._active_lock:
                    self._active.discard(uid)

    def _run(self, upload_id: str, plan: Plan, mission: Mission, vehicles: VehicleLinks) -> None:
        try:
            self._upload(upload_id, plan, mission, vehicles)
        finally:
            with self._active_lock:
                self._active.discard(upload_id)

    def _upload(self, upload_id: str, plan: Plan, mission: Mission, vehicles: VehicleLinks) -> None:
        if not self.store.update_upload(upload_id, state="running", owner=self.owner):
            log.warning("upload %s is not held by this replica: not started", upload_id)
            return
        lock = threading.Lock()

        def on_vehicle(uav: str, state: VehicleState) -> None:
            with lock:
                self.store.update_upload(upload_id, vehicles={uav: state}, owner=self.owner)

        try:
            results = dict(self.upload_fn(plan, mission, vehicles, on_vehicle))
        except Exception as exc:
            log.exception("upload %s failed", upload_id)
            self.store.update_upload(upload_id, state="failed", reason=f"{type(exc).__name__}: {exc}",
                                     owner=self.owner)
            self.observer.upload_finished("error")
            return
        for v in results.values():
            self.observer.upload_finished(v.get("state", "unknown"))
        ok = all(v.get("state") == "verified" for v in results.values())
        failed = sorted(uid for uid, v in results.items() if v.get("state") != "verified")
        self.store.update_upload(
            upload_id, state="done" if ok else "failed", vehicles=results,
            reason=None if ok else f"not verified: {', '.join(failed)}", owner=self.owner,
        )


def _activity(phase: str) -> str:
    """The vehicle state a transfer phase ('mission upload', 'fence verify', ...) is reported as."""
    from gcs.mavlink.states import VehicleActivity

    if phase == "verified":
        return "verified"
    if phase == "connecting":
        return str(VehicleActivity.CONNECTING.value)
    return str((VehicleActivity.VERIFYING if phase.endswith("verify") else VehicleActivity.UPLOADING).value)


def finished_state(result: UploadResult, url: str, attempts: int) -> VehicleState:
    """What the upload row records for one vehicle once its upload ended: the outcome and every part's."""
    return {
        "state": result.state.value, "phase": "finished", "items_sent": result.items_sent,
        "items_verified": result.items_verified,
        "items_total": result.mission_items + result.fence_items + result.rally_items,
        "mission_items": result.mission_items, "fence_items": result.fence_items, "rally_items": result.rally_items,
        "error": result.error, "seconds": round(result.seconds, 3), "url": url, "attempts": attempts,
        "parts": {name: {"state": p.state, "reason": p.reason} for name, p in result.part_results.items()},
        "notes": list(result.notes),
    }


def default_upload_function(timeout: float, cancel: threading.Event | None = None, attempts: int = 2,
                            home_limit: float | None = 20.0) -> UploadFunction:
    """Uploads through ``gcs.mavlink.upload.upload_fleet`` (the GCS link): every vehicle verified by download.

    Per-vehicle progress is reported at most every 0.2 s and on each phase change. A vehicle whose
    transfer failed (a link that stalled past the protocol's retries) is tried again, up to ``attempts``
    in all: the transfer is atomic and verified, so a retry cannot half-apply a plan. The obstacle world
    the mission builds share is built once for the upload and its retries.
    ``home_limit``: metres between a vehicle's home and the depot beyond which it is refused (None: unchecked).
    """

    def upload(
        plan: Plan, mission: Mission, vehicles: VehicleLinks, on_vehicle: Callable[[str, VehicleState], None],
    ) -> Mapping[str, VehicleState]:
        from gcs.mavlink.upload import UploadOptions, UploadState, VehicleProgress, upload_fleet, upload_world

        last: dict[str, tuple[str, float]] = {}

        def progress(uav: str, p: VehicleProgress) -> None:
            now = time.monotonic()
            phase, at = last.get(uav, ("", 0.0))
            if p.phase == phase and now - at < 0.2 and p.done < p.total:
                return
            last[uav] = (p.phase, now)
            on_vehicle(uav, {"state": _activity(p.phase), "phase": p.phase, "done": p.done, "total": p.total,
                             "url": vehicles[uav].url})

        options = UploadOptions(connect_timeout=min(timeout, 15.0), cancel=cancel, home_limit=home_limit)
        world = upload_world(mission, options)
        results = upload_fleet(plan, mission, vehicles, options, progress, world)
        tries = dict.fromkeys(results, 1)
        for _ in range(attempts - 1):
            again = {uav: vehicles[uav] for uav, r in results.items() if r.state is UploadState.FAILED}
            if not again or (cancel is not None and cancel.is_set()):
                break
            log.warning("retrying the upload to %s: %s", ", ".join(sorted(again)),
                        "; ".join(f"{u}: {results[u].error}" for u in sorted(again)))
            results.update(upload_fleet(plan, mission, again, options, progress, world))
            for uav in again:
                tries[uav] += 1
        return {uav: finished_state(r, vehicles[uav].url, tries[uav]) for uav, r in results.items()}

    return upload
