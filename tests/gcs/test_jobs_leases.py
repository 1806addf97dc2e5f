"""Job and upload leases in the store, on SQLite and PostgreSQL: one claimant per job under concurrency,
writes fenced by the owner, expired leases taken over, a restart taking back its own host's dead work."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time

from gcs.replica import gone_here, lost_leases, new_owner_id
from gcs.store import Store

MISSION = {"name": "m", "bounds": {"min": [0, 0, 0], "max": [10, 10, 10]}, "obstacles": [], "tasks": [1]}


def _add(store: Store, n: int) -> list[tuple[str, str]]:
    """``n`` queued missions as (mission id, job id)."""
    out = []
    for k in range(n):
        mission, job, _ = store.add_mission({**MISSION, "name": f"m{k}"}, f"m{k}")
        out.append((mission.id, job.id))
    return out


def test_concurrent_claimants_never_share_a_job(store: Store) -> None:
    jobs = [j for _, j in _add(store, 30)]
    claimed: dict[str, list[str]] = {}

    def claimant(owner: str) -> None:
        got = claimed.setdefault(owner, [])
        while (job := store.claim_next_job(owner, 30.0)) is not None:
            got.append(job.id)

    threads = [threading.Thread(target=claimant, args=(f"host/ns/{k}/t",)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    every = [j for got in claimed.values() for j in got]
    assert sorted(every) == sorted(jobs)  # each job claimed once, none left behind
    runs = store.job_runs()
    assert sorted(r.job_id for r in runs) == sorted(jobs)
    owner_of = {j: o for o, got in claimed.items() for j in got}
    assert all(r.owner == owner_of[r.job_id] and r.attempt == 1 for r in runs)


def test_an_expired_lease_is_taken_over_and_the_old_owner_is_fenced_off(store: Store) -> None:
    ((mid, job_id),) = _add(store, 1)
    old, new = "hostA/1/11/aa", "hostB/1/22/bb"
    job = store.claim_next_job(old, 0.4)
    assert job is not None and job.lease_owner == old and job.lease_expires_at is not None
    assert store.reclaim_expired(resume=True, max_attempts=3) == (0, 0)  # still held
    assert store.renew_job_leases(old, [job_id], 0.4) == {job_id}
    time.sleep(0.6)
    assert store.reclaim_expired(resume=True, max_attempts=3) == (1, 0)
    assert store.renew_job_leases(old, [job_id], 0.4) == set()  # the old owner learns it lost the job
    retry = store.claim_next_job(new, 30.0)
    assert retry is not None and retry.id == job_id and retry.attempts == 2
    # the old owner wakes up: its progress and its result are refused, the new run is untouched
    assert not store.update_progress(job_id, "stage3", 3, 1, 1, {}, owner=old)
    assert not store.finish_job(job_id, "done", plan_body='{"stale": 1}', owner=old)
    assert store.finish_job(job_id, "done", plan_body='{"fresh": 1}', owner=new)
    assert store.get_plan(mid) == '{"fresh": 1}'
    assert [(r.owner, r.attempt, r.outcome) for r in store.job_runs(job_id)] == [(old, 1, "lost"), (new, 2, "done")]


def test_an_expired_lease_past_max_attempts_fails_interrupted(store: Store) -> None:
    ((mid, _),) = _add(store, 1)
    assert store.claim_next_job("h/1/1/a", 0.1) is not None
    time.sleep(0.3)
    assert store.reclaim_expired(resume=True, max_attempts=1) == (0, 1)
    job = store.job_of(mid)
    assert job is not None and job.state == "failed" and job.reason == "interrupted"


def test_a_restart_takes_back_its_hosts_dead_holders_at_once_but_not_live_ones(store: Store) -> None:
    dead = subprocess.run([sys.executable, "-c", "from gcs.replica import new_owner_id; print(new_owner_id())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    assert gone_here(dead) and not gone_here(new_owner_id()) and not gone_here("elsewhere/1/1/a")
    a, b, c = (m for m, _ in _add(store, 3))
    assert store.claim_next_job(dead, 300.0) is not None  # a crashed process on this host
    assert store.claim_next_job("elsewhere/1/1/a", 300.0) is not None  # another host's live replica
    assert store.claim_next_job(f"{new_owner_id().rsplit('/', 1)[0]}/b", 300.0) is not None  # this process
    up_dead = store.add_upload(a, {}, {"u": {"state": "uploading"}}, owner=dead, lease_s=300.0)
    up_live = store.add_upload(b, {}, {"u": {"state": "uploading"}}, owner="elsewhere/1/1/a",
                               lease_s=300.0)
    assert store.reclaim_expired(resume=True, max_attempts=3) == (0, 0)  # no lease has run out
    assert store.recover_interrupted(resume=True, max_attempts=3) == (1, 0)  # only the dead process's job
    states = {m: store.job_of(m).state for m in (a, b, c)}  # type: ignore[union-attr]
    assert states == {a: "queued", b: "planning", c: "planning"}
    assert store.get_upload(a, up_dead.id).state == "failed"  # type: ignore[union-attr]
    assert store.get_upload(b, up_live.id).state == "queued"  # type: ignore[union-attr]


def test_an_upload_lease_that_runs_out_fails_it_and_fences_its_writer(store: Store) -> None:
    ((mid, _),) = _add(store, 1)
    up = store.add_upload(mid, {}, {"u": {"state": "pending"}}, owner="h/1/1/a", lease_s=0.3)
    assert store.update_upload(up.id, state="running", owner="h/1/1/a")
    assert not store.update_upload(up.id, vehicles={"u": {"state": "uploading"}}, owner="h/2/2/b")
    time.sleep(0.5)
    store.reclaim_expired(resume=True, max_attempts=3)
    rec = store.get_upload(mid, up.id)
    assert rec is not None and rec.state == "failed" and rec.reason == "interrupted"
    assert rec.vehicles["u"] == {"state": "failed", "error": "interrupted"}
    assert not store.update_upload(up.id, state="done", owner="h/1/1/a")  # the late writer cannot undo it
    assert store.renew_upload_leases("h/1/1/a", [up.id], 1.0) == set()


def test_pid_of_this_process_is_never_gone() -> None:
    assert not gone_here(new_owner_id()) and str(os.getpid()) in new_owner_id()


def test_a_heartbeat_reports_the_leases_taken_over_and_a_failed_renewal_loses_none() -> None:
    log = logging.getLogger("test.leases")
    assert lost_leases(lambda ids: {"a"}, ["a", "b"], log, "renewal failed") == {"b"}
    asked: list[object] = []
    assert lost_leases(lambda ids: asked.append(ids) or set(), [], log, "renewal failed") == set() and not asked

    def broken(ids: object) -> set[str]:
        raise OSError("database gone")

    assert lost_leases(broken, ["a"], log, "renewal failed") == set()
