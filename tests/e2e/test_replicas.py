"""Two service replicas on one PostgreSQL database: every mission is planned exactly once, event streams
work from either replica, and a replica killed with kill -9 mid-plan has its job finished by the other
once the lease runs out, nothing lost or duplicated (counted in the store's job_runs log).

The replicas are real separate processes (uvicorn) on 127.0.0.1; the planner is the stand-in of
tests.gcs.api.standin so that plans take a known time and one is reliably in flight when the kill lands.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from gcs.store import Store
from tests.gcs.api.support import postgres_or_skip
from tests.support.plans import stand_in_mission
from tests.support.ports import free_loopback_ports

pytestmark = [pytest.mark.postgres, pytest.mark.timeout(600)]  # two service processes on 2 shared cores

ROOT = Path(__file__).resolve().parents[2]
LEASE_S, HEARTBEAT_S = 10.0, 1.0  # generous: at load 27 on the 2 shared cores one renewal waited 12 s

LAUNCHER = """
import uvicorn
from tests.gcs.api.standin import quick_plan
from gcs.api.app import create_app
from gcs.settings import ServiceSettings
uvicorn.run(create_app(ServiceSettings(), plan_fn=quick_plan), host="127.0.0.1", port={port}, log_level="warning")
"""


class Replica:
    """One `gcs serve`-like service process over the shared database."""

    def __init__(self, tmp: Path, url: str, name: str) -> None:
        self.port = free_loopback_ports(1)[0]
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "DATABASE_URL": url, "GCS_PATH_DB_DIR": str(tmp / "pathdb"), "GCS_PLAN_WORKERS": "2",
               "GCS_LEASE_SECONDS": str(LEASE_S), "GCS_HEARTBEAT_SECONDS": str(HEARTBEAT_S),
               "GCS_QUEUE_LIMIT": "100"}
        self.log_path = tmp / f"replica-{name}.log"
        self.log = open(self.log_path, "w")  # noqa: SIM115
        self.proc = subprocess.Popen([sys.executable, "-c", LAUNCHER.format(port=self.port)], env=env,
                                     stdout=self.log, stderr=subprocess.STDOUT, cwd=ROOT)
        self.http = httpx.Client(base_url=self.url, timeout=10)
        deadline = time.monotonic() + 180  # the shared machine has been seen at load 29: imports take long
        while True:
            try:
                if self.http.get("/healthz").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert self.proc.poll() is None, self.log_path.read_text()
            assert time.monotonic() < deadline, "replica did not come up"
            time.sleep(0.1)

    def owns(self, owner: str | None) -> bool:
        """Whether a lease owner id (host/pidns/pid/token) is this process's."""
        return owner is not None and owner.split("/")[2] == str(self.proc.pid)

    def post(self, body: dict[str, Any]) -> str:
        r = self.http.post("/v1/missions", json=body)
        assert r.status_code == 202, r.text
        return str(r.json()["id"])

    def status(self, mid: str) -> dict[str, Any]:
        r = self.http.get(f"/v1/missions/{mid}")
        assert r.status_code == 200, r.text
        body: dict[str, Any] = r.json()
        return body

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.http.close()
        self.log.close()


@pytest.fixture
def database() -> Iterator[str]:
    """A PostgreSQL database of this test's own, dropped afterwards."""
    import psycopg

    base = postgres_or_skip()
    name = f"replicas_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    admin = base.replace("+psycopg", "")
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    yield base.rsplit("/", 1)[0] + "/" + name
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def replicas(tmp_path: Path, database: str) -> Iterator[tuple[Replica, Replica, Store]]:
    first = Replica(tmp_path, database, "a")  # migrates the new database before the second one starts
    started = [first]
    try:
        second = Replica(tmp_path, database, "b")
        started.append(second)
        store = Store(database)
        yield first, second, store
        store.close()
    finally:
        for r in started:
            r.stop()


def _wait_all(replica: Replica, ids: list[str], timeout: float) -> list[dict[str, Any]]:
    deadline = time.monotonic() + timeout
    for mid in ids:
        while (s := replica.status(mid))["status"] not in ("done", "failed", "cancelled"):
            assert time.monotonic() < deadline, s
            time.sleep(0.1)
    return [replica.status(mid) for mid in ids]


def _plans_in_store(store: Store) -> int:
    from sqlalchemy import func, select

    from gcs.store import PlanRow

    with store.session() as s:
        return int(s.scalar(select(func.count()).select_from(PlanRow)) or 0)


def test_twenty_missions_on_two_replicas_are_each_planned_once(replicas: tuple[Replica, Replica, Store]) -> None:
    a, b, store = replicas
    ids = [(a if k % 2 == 0 else b).post(stand_in_mission("slow:0.6", k + 1)) for k in range(20)]
    # the event stream of a mission posted to A, read from B: events come from the store, not from A's memory
    events: list[dict[str, Any]] = []
    with b.http.stream("GET", f"/v1/missions/{ids[0]}/events", timeout=60) as stream:
        for line in stream.iter_lines():
            if line.startswith("data:"):
                events.append(json.loads(line[5:]))
    assert events[-1]["status"] == "done", events[-1]
    ends = _wait_all(a, ids, timeout=120)
    assert [e["status"] for e in ends] == ["done"] * 20, [e for e in ends if e["status"] != "done"]
    assert all(e["attempts"] == 1 for e in ends)
    runs = store.job_runs()
    jobs = {store.job_of(mid).id: mid for mid in ids}  # type: ignore[union-attr]
    assert sorted(r.job_id for r in runs) == sorted(jobs)  # one start per job, no job started twice
    assert all(r.outcome == "done" and r.attempt == 1 for r in runs), runs
    owners = {r.owner for r in runs}
    assert all(a.owns(o) or b.owns(o) for o in owners), owners
    assert any(a.owns(o) for o in owners) and any(b.owns(o) for o in owners), "one replica planned everything"
    assert _plans_in_store(store) == 20
    assert a.http.get(f"/v1/missions/{ids[1]}/plan").status_code == 200  # posted to B, read from A


def test_a_replica_killed_mid_plan_has_its_job_finished_by_the_other(
    replicas: tuple[Replica, Replica, Store],
) -> None:
    a, b, store = replicas
    ids = [a.post(stand_in_mission("slow:4", k + 1)) for k in range(4)]
    ids += [b.post(stand_in_mission("slow:0.5", k + 11)) for k in range(6)]
    deadline = time.monotonic() + 30
    while True:  # a plan of A's in flight (its progress written), with the lease as A last renewed it
        mine = [j for j in (store.job_of(mid) for mid in ids)
                if j is not None and j.state == "planning" and a.owns(j.lease_owner) and j.done > 0]
        if mine:
            break
        assert time.monotonic() < deadline, [store.job_of(mid) for mid in ids]
        time.sleep(0.05)
    a.kill9()
    ends = _wait_all(b, ids, timeout=120)
    assert [e["status"] for e in ends] == ["done"] * 10, ends
    job = store.job_of(mine[0].mission_id)
    assert job is not None and b.owns(job.lease_owner) and job.attempts == 2
    runs = store.job_runs(job.id)
    assert [(a.owns(r.owner), r.attempt, r.outcome) for r in runs] == [(True, 1, "lost"), (False, 2, "done")], runs
    # B took it over only once A's lease ran out (A may have renewed it after we read it: later, not earlier)
    seen_expiry = mine[0].lease_expires_at
    assert seen_expiry is not None and runs[1].started_at >= seen_expiry, (runs, seen_expiry)
    # nothing lost or duplicated: every mission has its plan, every job exactly one finished run
    assert _plans_in_store(store) == 10
    all_runs = store.job_runs()
    done_runs = sorted(r.job_id for r in all_runs if r.outcome == "done")
    assert done_runs == sorted(store.job_of(mid).id for mid in ids)  # type: ignore[union-attr]
    assert all(r.outcome in ("done", "lost") for r in all_runs), all_runs
    assert all(a.owns(r.owner) for r in all_runs if r.outcome == "lost")  # only the killed replica lost work
