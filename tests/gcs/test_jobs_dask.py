"""The whole plan job on a Dask cluster (a LocalCluster on loopback): the same plan as in-process for the
same seed, progress still written to the job row, and a cancel honoured at the next progress report."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gcs.jobs import PlanRunner
from gcs.store import JobRecord, Store
from planner.model import Mission, Plan
from planner.scenarios import generate
from tests.support.ports import free_loopback_ports


def reports_for_ever(mission: Mission, progress: Any = None, **_: Any) -> Plan:
    """A plan that never ends but reports progress: only a cancel stops it."""
    k = 0
    while True:
        progress("stage2-search", k, 10**9)
        k += 1
        time.sleep(0.05)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """One in-process Dask worker thread behind a TCP scheduler; every listener on 127.0.0.1 and our ports
    (the scheduler's and the worker's dashboards would otherwise take 8787 and a random port)."""
    from distributed import LocalCluster

    scheduler, worker, dashboard, worker_dashboard = free_loopback_ports(4)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                      scheduler_port=scheduler, port=worker, dashboard_address=f"127.0.0.1:{dashboard}",
                      worker_dashboard_address=f"127.0.0.1:{worker_dashboard}") as lc:
        yield lc


def _store(tmp_path: Path) -> Store:
    s = Store(f"sqlite:///{tmp_path / 'db.sqlite3'}")
    s.migrate()
    return s


def _wait(store: Store, mission_id: str, timeout: float = 120) -> JobRecord:
    deadline = time.monotonic() + timeout
    while (job := store.job_of(mission_id)) is not None and job.state not in ("done", "failed", "cancelled"):
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
    assert job is not None
    return job


def _comparable(plan_json: str) -> dict[str, Any]:
    body: dict[str, Any] = Plan.model_validate_json(plan_json).model_dump(mode="json", by_alias=True)
    body.pop("timings")  # seconds per stage: wall-clock, the only part that may differ
    return body


def test_the_whole_job_on_dask_gives_the_in_process_plan(tmp_path: Path, cluster: Any) -> None:
    from planner.pipeline import plan_mission

    mission = generate("demo", 3)
    local = plan_mission(mission)  # what the service's planning process runs without Dask
    store = _store(tmp_path)
    runner = PlanRunner(store, workers=1, dask_scheduler=str(cluster.scheduler_address))
    runner.start()
    try:
        assert "plan" not in cluster.scheduler.task_prefixes
        mid = store.add_mission(mission.model_dump(mode="json", by_alias=True), "demo")[0].id
        runner.notify()
        job = _wait(store, mid)
        assert job.state == "done", job.reason
        assert set(job.stage_seconds) >= {"stage1", "stage2", "stage3"}  # progress came back from the cluster
        body = store.get_plan(mid)
        assert body is not None
        assert _comparable(body) == _comparable(local.model_dump_json(by_alias=True))
        assert "plan" in cluster.scheduler.task_prefixes  # the job ran as a task of the cluster, not locally
    finally:
        runner.stop()
        store.close()


def test_a_cancel_reaches_the_task_on_dask(tmp_path: Path, cluster: Any) -> None:
    store = _store(tmp_path)
    runner = PlanRunner(store, reports_for_ever, workers=1, dask_scheduler=str(cluster.scheduler_address))
    runner.start()
    try:
        mid = store.add_mission(generate("demo", 1).model_dump(mode="json", by_alias=True), "demo")[0].id
        runner.notify()
        deadline = time.monotonic() + 60
        while (job := store.job_of(mid)) is not None and job.done < 3:  # the remote task is reporting
            assert time.monotonic() < deadline, job
            time.sleep(0.05)
        store.request_cancel(mid)
        runner.cancel(mid)
        job = _wait(store, mid, timeout=30)
        assert job.state == "cancelled" and job.reason == "cancelled by request", job
        deadline = time.monotonic() + 20  # and the task itself stopped: the worker thread is free again
        while any(ts.state == "processing" for ts in cluster.scheduler.tasks.values()):
            assert time.monotonic() < deadline, dict(cluster.scheduler.tasks)
            time.sleep(0.1)
    finally:
        runner.stop()
        store.close()
