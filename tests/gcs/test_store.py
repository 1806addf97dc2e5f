"""The store against SQLite and PostgreSQL: migrations, idempotency, job life cycle, crash recovery."""

from __future__ import annotations

import pytest
from sqlalchemy import inspect

from gcs.store import IdempotencyConflict, Store, world_key

MISSION = {"name": "m", "bounds": {"min": [0, 0, 0], "max": [10, 10, 10]}, "obstacles": [], "tasks": [1]}


def test_migrations_create_every_table_and_are_repeatable(store: Store) -> None:
    store.migrate()  # a second start is a no-op
    tables = set(inspect(store.engine).get_table_names())
    assert {"missions", "jobs", "plans", "uploads", "alembic_version"} <= tables


def test_idempotency_key(store: Store) -> None:
    m1, j1, created1 = store.add_mission(MISSION, "m", "key-1")
    m2, j2, created2 = store.add_mission(MISSION, "m", "key-1")
    assert created1 and not created2 and m1.id == m2.id and j1.id == j2.id
    with pytest.raises(IdempotencyConflict):
        store.add_mission({**MISSION, "name": "other"}, "other", "key-1")
    assert store.find_idempotent("key-1", MISSION) is not None
    assert store.find_idempotent("key-2", MISSION) is None
    assert store.count_missions() == 1


def test_job_life_cycle_in_fifo_order(store: Store) -> None:
    a = store.add_mission(MISSION, "a")[0]
    b = store.add_mission({**MISSION, "name": "b"}, "b")[0]
    first = store.claim_next_job()
    assert first is not None and first.mission_id == a.id and first.state == "planning" and first.attempts == 1
    store.update_progress(first.id, "stage2", 2, 3, 7, {"stage1": 1.5})
    job = store.job_of(a.id)
    assert job is not None and (job.stage, job.stage_index, job.done, job.total) == ("stage2", 2, 3, 7)
    assert store.finish_job(first.id, "done", plan_body='{"plan": 1}', stage_seconds={"stage1": 1.5, "stage2": 2})
    assert not store.finish_job(first.id, "failed", "late")  # an ended job stays ended
    assert store.get_plan(a.id) == '{"plan": 1}'
    second = store.claim_next_job()
    assert second is not None and second.mission_id == b.id
    assert store.claim_next_job() is None
    assert store.jobs_by_state() == {"queued": 0, "planning": 1, "done": 1, "failed": 0, "cancelled": 0}
    listed = store.list_missions()
    assert [m.id for m, _ in listed] == [b.id, a.id]


def test_cancel_queued_and_flag_running(store: Store) -> None:
    a = store.add_mission(MISSION, "a")[0]
    b = store.add_mission({**MISSION, "name": "b"}, "b")[0]
    running = store.claim_next_job()
    assert running is not None
    flagged = store.request_cancel(a.id)
    assert flagged is not None and flagged.state == "planning" and flagged.cancel_requested
    assert store.cancel_requested(running.id)
    queued = store.request_cancel(b.id)
    assert queued is not None and queued.state == "cancelled"
    assert store.request_cancel("0" * 32) is None


def test_recovery_after_a_crash_never_leaves_planning(store: Store) -> None:
    ids = [store.add_mission({**MISSION, "name": str(i)}, str(i))[0].id for i in range(3)]
    for _ in ids:
        assert store.claim_next_job() is not None
    up = store.add_upload(ids[0], {"vehicles": {}}, {"uav1": {"state": "uploading"}, "uav2": {"state": "verified"}})
    store.update_upload(up.id, state="running")
    assert store.recover_interrupted(resume=True, max_attempts=3) == (3, 0)
    assert store.jobs_by_state()["queued"] == 3
    rec = store.get_upload(ids[0], up.id)
    assert rec is not None and rec.state == "failed" and rec.reason == "interrupted"
    assert rec.vehicles["uav1"]["state"] == "failed" and rec.vehicles["uav2"]["state"] == "verified"
    # attempts count: the third start that is interrupted again fails the job
    for _attempt in range(2):
        while store.claim_next_job() is not None:
            pass
        store.recover_interrupted(resume=True, max_attempts=3)
    jobs = [store.job_of(i) for i in ids]
    assert all(j is not None and j.state == "failed" and j.reason == "interrupted" for j in jobs)
    # without resume every interrupted job fails at once
    other = store.add_mission({**MISSION, "name": "x"}, "x")[0]
    assert store.claim_next_job() is not None
    assert store.recover_interrupted(resume=False, max_attempts=3) == (0, 1)
    job = store.job_of(other.id)
    assert job is not None and job.state == "failed" and job.reason == "interrupted"


def test_uploads_merge_vehicle_states(store: Store) -> None:
    m = store.add_mission(MISSION, "m")[0]
    pending = {"uav1": {"state": "pending"}, "uav2": {"state": "pending"}}
    up = store.add_upload(m.id, {"vehicles": {"uav1": {}}}, pending)
    store.update_upload(up.id, vehicles={"uav1": {"state": "verified", "items_sent": 5}})
    store.update_upload(up.id, state="done")
    rec = store.get_upload(m.id, up.id)
    assert rec is not None and rec.state == "done" and rec.finished_at is not None
    assert rec.vehicles == {"uav1": {"state": "verified", "items_sent": 5}, "uav2": {"state": "pending"}}
    assert store.get_upload("f" * 32, up.id) is None
    assert [u.id for u in store.list_uploads(m.id)] == [up.id]


def test_world_key_ignores_tasks_and_fleet() -> None:
    assert world_key(MISSION) == world_key({**MISSION, "tasks": [2, 3], "fleet": [1]})
    assert world_key(MISSION) != world_key({**MISSION, "obstacles": [{"kind": "box"}]})
