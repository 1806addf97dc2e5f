"""The live flight monitor in headless Chromium against a mock flight: one marker per vehicle, moving as the
flight's event stream arrives, flown tracks drawn, phases shown; a screenshot under artifacts/."""

from __future__ import annotations

import re
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from gcs.api.app import create_app
from gcs.settings import ConfiguredVehicle
from sitl_mocks.fleet import MockFleet
from tests.gcs.api.support import LiveServer, make_settings
from tests.gcs.api.test_viewer import ARTIFACTS, FLAGS, chromium_or_skip
from tests.gcs.flights.plans import short_mission_and_plan, short_plan_fn
from tests.support.plans import home_of

SPEEDUP = 2.0  # a flight of about 15 s wall: a dozen of the stream's updates


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[LiveServer, str]]:
    mission, _ = short_mission_and_plan()
    with MockFleet(2, "px4", speedup=SPEEDUP, home=home_of(mission)) as fleet:
        vehicles = {f"m{i + 1}": ConfiguredVehicle(url=fleet.urls[i], system_id=fleet.system_ids[i]) for i in range(2)}
        settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'gcs.sqlite3'}", None), vehicles=vehicles)
        server = LiveServer(create_app(settings, plan_fn=short_plan_fn))
        try:
            body = mission.model_dump(mode="json", by_alias=True)
            mid = httpx.post(f"{server.url}/v1/missions", json=body).json()["id"]
            _until(lambda: httpx.get(f"{server.url}/v1/missions/{mid}").json()["status"] == "done", "the plan")
            _until(lambda: all(v["status"] == "connected" and v["state"]["home"] and v["state"]["gps_fix"] == 3
                               for v in httpx.get(f"{server.url}/v1/vehicles").json()["items"]), "the vehicles")
            yield server, mid
        finally:
            server.stop()


def _until(pred: object, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def test_live_monitor_shows_the_vehicles_moving(served: tuple[LiveServer, str]) -> None:
    exe = chromium_or_skip()
    server, mid = served
    r = httpx.post(f"{server.url}/v1/missions/{mid}/flights", json={
        "vehicles": {"uav1": {"vehicle": "m1"}, "uav2": {"vehicle": "m2"}}, "mode": "trajectory",
        "time_scale": SPEEDUP})
    assert r.status_code == 202, r.text
    fid = r.json()["id"]
    page = httpx.get(f"{server.url}/missions/{mid}/flights/{fid}/view")
    assert page.status_code == 200 and all(s.startswith("/static/") for s in re.findall(r'src="([^"]+)"', page.text))
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "flight-monitor.png"
    shot.unlink(missing_ok=True)
    # virtual time stands still while the event stream is open: the page is dumped once the flight ended
    run = subprocess.run([exe, *FLAGS, "--enable-logging=stderr", "--v=0", "--window-size=1400,1200",
                          f"--screenshot={shot}", "--dump-dom", f"{server.url}/missions/{mid}/flights/{fid}/view"],
                         capture_output=True, text=True, timeout=240)
    bad = [ln for ln in run.stderr.splitlines() if "CONSOLE" in ln and
           re.search(r"uncaught|error|failed to load", ln, re.IGNORECASE)]
    assert not bad, bad
    body = re.search(r"<body[^>]*>", run.stdout)
    assert body is not None, run.stdout[:500]
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(0)))
    assert attrs.get("state") == "ended" and "errors" not in attrs, attrs
    assert attrs["vehicles"] == "2", attrs  # one live marker per vehicle of the flight
    moves = dict(kv.split(":") for kv in attrs["moves"].split(","))
    assert set(moves) == {"uav1", "uav2"} and all(int(n) >= 3 for n in moves.values()), attrs
    assert int(attrs["updates"]) >= 5, attrs
    phases = dict(kv.split(":") for kv in attrs["phases"].split(","))
    assert phases == {"uav1": "landed", "uav2": "landed"}, attrs
    flown = dict(kv.split(":") for kv in attrs["flown"].split(","))
    assert all(int(n) > 10 for n in flown.values()), attrs
    assert shot.is_file() and shot.stat().st_size > 50_000  # drawn plots, not a blank page
    assert httpx.get(f"{server.url}/v1/missions/{mid}/flights/{fid}").json()["state"] == "done"
