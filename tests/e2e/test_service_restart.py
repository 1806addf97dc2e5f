"""kill -9 of the service during plans and during an upload: after a restart nothing accepted is lost,
every interrupted plan is resumed (or failed 'interrupted' when resuming is off), never stuck 'planning'.

The service runs as a real separate process (uvicorn) on 127.0.0.1; the planner is the stand-in of
tests.gcs.api.standin so that a plan is reliably in flight when the kill lands.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.support.plans import stand_in_mission

ROOT = Path(__file__).resolve().parents[2]

LAUNCHER = """
import uvicorn
from tests.gcs.api.standin import quick_plan
from gcs.api.app import create_app
from gcs.settings import ServiceSettings
uvicorn.run(create_app(ServiceSettings(), plan_fn=quick_plan), host="127.0.0.1", port={port}, log_level="warning")
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Service:
    """One run of the service process over a given database file."""

    def __init__(self, tmp: Path, db: Path, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        code = LAUNCHER.format(port=self.port)
        full_env = {**os.environ, "DATABASE_URL": f"sqlite:///{db}", "GCS_PATH_DB_DIR": str(tmp / "pathdb"),
                    "GCS_PLAN_WORKERS": "2", **(env or {})}
        self.log = open(tmp / f"service-{self.port}.log", "w")  # noqa: SIM115
        self.proc = subprocess.Popen([sys.executable, "-c", code], env=full_env, stdout=self.log,
                                     stderr=subprocess.STDOUT, cwd=ROOT)
        self.http = httpx.Client(base_url=self.url, timeout=10)
        deadline = time.monotonic() + 60
        while True:
            try:
                if self.http.get("/healthz").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert self.proc.poll() is None, (tmp / f"service-{self.port}.log").read_text()
            assert time.monotonic() < deadline, "service did not come up"
            time.sleep(0.1)

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.http.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.http.close()
        self.log.close()

    def status(self, mid: str) -> dict[str, Any]:
        r = self.http.get(f"/v1/missions/{mid}")
        assert r.status_code == 200, r.text
        body: dict[str, Any] = r.json()
        return body

    def wait(self, mid: str, states: tuple[str, ...], timeout: float = 60) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while (s := self.status(mid))["status"] not in states:
            assert time.monotonic() < deadline, s
            time.sleep(0.1)
        return s


@pytest.fixture
def services(tmp_path: Path) -> Iterator[list[Service]]:
    started: list[Service] = []
    yield started
    for s in started:
        s.stop()


def test_kill9_during_plans_then_resume(tmp_path: Path, services: list[Service]) -> None:
    db = tmp_path / "gcs.sqlite3"
    first = Service(tmp_path, db)
    services.append(first)
    ids = [first.http.post("/v1/missions", json=stand_in_mission("slow:2", s)).json()["id"] for s in (1, 2, 3)]
    first.wait(ids[0], ("planning",))
    while first.status(ids[0])["progress"] is None:
        time.sleep(0.05)
    first.kill9()

    second = Service(tmp_path, db)
    services.append(second)
    listed = {m["id"] for m in second.http.get("/v1/missions").json()["items"]}
    assert listed == set(ids)  # every accepted mission is still there
    ends = [second.wait(mid, ("done", "failed"), timeout=90) for mid in ids]
    assert [e["status"] for e in ends] == ["done"] * 3, ends
    assert ends[0]["attempts"] == 2  # interrupted once, resumed once
    assert second.http.get(f"/v1/missions/{ids[0]}/plan").status_code == 200


@pytest.mark.slow
def test_kill9_without_resume_marks_interrupted(tmp_path: Path, services: list[Service]) -> None:
    db = tmp_path / "gcs.sqlite3"
    first = Service(tmp_path, db)
    services.append(first)
    mid = first.http.post("/v1/missions", json=stand_in_mission("slow:20", 1)).json()["id"]
    first.wait(mid, ("planning",))
    first.kill9()
    second = Service(tmp_path, db, env={"GCS_RESUME_INTERRUPTED": "false"})
    services.append(second)
    s = second.status(mid)
    assert s["status"] == "failed" and s["reason"] == "interrupted", s


@pytest.mark.slow
def test_kill9_during_upload(tmp_path: Path, services: list[Service]) -> None:
    from planner.model import Mission
    from sitl_mocks.faults import Faults
    from sitl_mocks.fleet import MockFleet
    from tests.support.plans import home_of

    db = tmp_path / "gcs.sqlite3"
    first = Service(tmp_path, db)
    services.append(first)
    mission = stand_in_mission("upload-kill", 1)
    mid = first.http.post("/v1/missions", json=mission).json()["id"]
    first.wait(mid, ("done",))
    uavs = [u["id"] for u in mission["fleet"]]
    home = home_of(Mission.model_validate(mission))  # the vehicles stand at the depot (the upload checks it)
    with MockFleet(len(uavs), "px4", faults=Faults(delay=0.05), home=home) as fleet:  # slow links: ~10 s per upload
        vehicles = {u: {"url": url, "system_id": sid, "autopilot": "px4"}
                    for u, url, sid in zip(uavs, fleet.urls, fleet.system_ids, strict=True)}
        up = first.http.post(f"/v1/missions/{mid}/uploads", json={"vehicles": vehicles}).json()
        deadline = time.monotonic() + 30
        while True:
            st = first.http.get(up["status_url"]).json()
            if st["status"] == "running" and any((v.get("done") or 0) > 0 for v in st["vehicles"].values()):
                break
            assert time.monotonic() < deadline and st["status"] != "done", st
            time.sleep(0.05)
        first.kill9()

        second = Service(tmp_path, db)
        services.append(second)
        st = second.http.get(up["status_url"]).json()
        assert st["status"] == "failed" and st["reason"] == "interrupted", st
        assert all(v["state"] in ("failed", "verified") for v in st["vehicles"].values())
        assert any(v.get("error") == "interrupted" for v in st["vehicles"].values())
        assert second.status(mid)["status"] == "done"  # the plan itself is intact
        # the operator re-issues the upload; it verifies on every vehicle
        fast = {u: {**v} for u, v in vehicles.items()}
        again = second.http.post(f"/v1/missions/{mid}/uploads", json={"vehicles": fast}).json()
        deadline = time.monotonic() + 90
        while (st := second.http.get(again["status_url"]).json())["status"] not in ("done", "failed"):
            assert time.monotonic() < deadline, st
            time.sleep(0.2)
        assert st["status"] == "done", st
        assert all(v["state"] == "verified" for v in st["vehicles"].values())
