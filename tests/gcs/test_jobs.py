"""The planning job runner: worker processes, progress rows, cancellation, crashes of a worker, and the
stage-1 path database shared by missions over the same world (the last one with the real pipeline)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from gcs.jobs import PlanRunner, stage_number
from gcs.store import JobRecord, Store
from planner.model import Mission, Plan
from planner.scenarios import generate
from tests.support.links import vehicle_links


def dies(mission: Mission, **_: Any) -> Plan:
    """A planner whose process dies without a word (as an OOM kill would)."""
    os._exit(3)


def never_reports(mission: Mission, **_: Any) -> Plan:
    time.sleep(60)
    raise AssertionError("not reached")


def tells_its_priority(mission: Mission, **_: Any) -> Plan:
    """Fails with the planning process's scheduling class and nice value in the reason."""
    raise RuntimeError(f"class {os.sched_getscheduler(0)} nice {os.nice(0)}")


class Recorder:
    def __init__(self) -> None:
        self.stages: list[tuple[str, float]] = []
        self.jobs: list[str] = []

    def stage_finished(self, stage: str, seconds: float) -> None:
        self.stages.append((stage, seconds))

    def job_finished(self, state: str) -> None:
        self.jobs.append(state)

    def upload_finished(self, result: str) -> None:
        pass


def _store(tmp_path: Path) -> Store:
    s = Store(f"sqlite:///{tmp_path / 'db.sqlite3'}")
    s.migrate()
    return s


def _wait(store: Store, mission_id: str, timeout: float = 60) -> JobRecord:
    deadline = time.monotonic() + timeout
    while True:
        job = store.job_of(mission_id)
        assert job is not None
        if job.state in ("done", "failed", "cancelled"):
            return job
        assert time.monotonic() < deadline, job
        time.sleep(0.05)


def _body(mission: Mission) -> dict[str, Any]:
    return mission.model_dump(mode="json", by_alias=True)


def test_stage_numbers() -> None:
    seen: list[str] = []
    assert [stage_number(s, seen) for s in ("stage1", "stage2-search", "stage3", "other", "more", "other")] == [
        1, 2, 3, 1, 2, 1]


def test_a_dead_worker_fails_its_job_with_the_exit_code(tmp_path: Path) -> None:
    store = _store(tmp_path)
    rec = Recorder()
    runner = PlanRunner(store, dies, workers=1, observer=rec)
    runner.start()
    try:
        mid = store.add_mission(_body(generate("demo", 1)), "demo")[0].id
        runner.notify()
        job = _wait(store, mid)
        assert job.state == "failed" and job.reason == "planning process died (exit code 3)"
        assert rec.jobs == ["failed"]
    finally:
        runner.stop()


@pytest.mark.parametrize(("idle_class", "expected"), [(True, f"class {os.SCHED_IDLE} nice 0"),
                                                       (False, f"class {os.SCHED_OTHER} nice 10")])
def test_planning_processes_leave_the_cpu_to_the_api(tmp_path: Path, idle_class: bool, expected: str) -> None:
    store = _store(tmp_path)
    runner = PlanRunner(store, tells_its_priority, workers=1, nice=10, idle_class=idle_class)
    runner.start()
    try:
        mid = store.add_mission(_body(generate("demo", 1)), "demo")[0].id
        runner.notify()
        job = _wait(store, mid)
        assert job.state == "failed" and job.reason == f"RuntimeError: {expected}"
    finally:
        runner.stop()


def test_a_worker_deaf_to_cancel_is_terminated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("gcs.jobs._CANCEL_GRACE_S", 0.5)
    store = _store(tmp_path)
    runner = PlanRunner(store, never_reports, workers=1)
    runner.start()
    try:
        mid = store.add_mission(_body(generate("demo", 1)), "demo")[0].id
        runner.notify()
        while runner.running_jobs() == 0:
            time.sleep(0.02)
        store.request_cancel(mid)
        runner.cancel(mid)
        job = _wait(store, mid, timeout=20)
        assert job.state == "cancelled" and "terminated" in (job.reason or "")
    finally:
        runner.stop()


def test_missions_over_one_world_share_stage1_paths(tmp_path: Path) -> None:
    """The second mission over the same world plans no new pair: every path comes from the database."""
    from gcs.pathdb import open_path_store

    store = _store(tmp_path)
    rec = Recorder()
    runner = PlanRunner(store, workers=1, path_db_dir=tmp_path / "pathdb", observer=rec)
    runner.start()
    try:
        full = generate("demo", 1)
        first = store.add_mission(_body(full), "first")[0].id
        runner.notify()
        assert _wait(store, first, timeout=120).state == "done"
        paths = open_path_store(tmp_path / "pathdb")
        stored = len(paths)
        assert stored > 0
        fewer = full.model_copy(update={"name": "subset", "tasks": full.tasks[:-2]})
        second = store.add_mission(_body(fewer), "subset")[0].id
        runner.notify()
        job = _wait(store, second, timeout=120)
        assert job.state == "done" and set(job.stage_seconds) >= {"stage1", "stage3"}
        assert len(paths) == stored  # nothing new to plan
        paths.close()
        assert {s for s, _ in rec.stages} >= {"stage1", "stage3"} and rec.jobs == ["done", "done"]
    finally:
        runner.stop()


def test_a_graceful_stop_requeues_running_plans_without_counting_them(tmp_path: Path) -> None:
    store = _store(tmp_path)
    runner = PlanRunner(store, never_reports, workers=1)
    runner.start()
    mid = store.add_mission(_body(generate("demo", 1)), "demo")[0].id
    runner.notify()
    while runner.running_jobs() == 0:
        time.sleep(0.02)
    runner.stop()
    job = store.job_of(mid)
    assert job is not None and job.state == "queued" and job.attempts == 0


@pytest.mark.parametrize(("attempts", "expected"), [(1, "failed"), (2, "verified")])
def test_an_upload_whose_link_stalls_once_is_retried_and_verified(attempts: int, expected: str) -> None:
    """A link silent for longer than the protocol's retries fails the transfer; the retry verifies it."""
    from gcs.jobs import default_upload_function
    from gcs.mavlink.upload import VehicleLink
    from sitl_mocks.faults import Faults
    from sitl_mocks.fleet import MockFleet
    from tests.support.plans import example_mission, home_of, straight_plan

    mission = example_mission()
    plan = straight_plan(mission, {"uav1": ["t01", "t06"]}, cruise_altitude=30.0)
    upload = default_upload_function(30.0, attempts=attempts)
    with MockFleet(1, "px4", faults=Faults(drop_at_item=3, drop_for=1.8), home=home_of(mission)) as fleet:
        link = vehicle_links(fleet, ["uav1"])["uav1"]
        result = upload(plan, mission, {"uav1": VehicleLink(url=link.url, system_id=link.system_id)},
                        lambda uav, state: None)
    assert result["uav1"]["state"] == expected, result
    assert result["uav1"]["attempts"] == attempts
    if expected == "verified":
        assert result["uav1"]["items_verified"] == result["uav1"]["items_total"] > 0
        assert result["uav1"]["parts"]["mission"] == {"state": "verified", "reason": None}
