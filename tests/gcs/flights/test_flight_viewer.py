"""The live flight monitor in headless Chromium against a mock flight: one marker per vehicle, moving as the
flight's event stream arrives, flown tracks drawn, phases shown; a screenshot under artifacts/."""

from __future__ import annotations

import base64
import json
import re
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from gcs.api.app import create_app
from gcs.settings import ConfiguredVehicle
from sitl_mocks.fleet import MockFleet
from tests.gcs.api.support import LiveServer, make_settings
from tests.gcs.api.test_viewer import ARTIFACTS, FLAGS, chromium_or_skip
from tests.gcs.flights.plans import short_mission_and_plan, short_plan_fn
from tests.support.plans import home_of

SPEEDUP = 1.0  # a flight of about 25 s wall: some twenty of the stream's updates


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


class Browser:
    """Headless Chromium driven over the DevTools protocol (its debugging port on loopback): navigate, read the
    page's body dataset while the flight runs (real time: the event stream stays open), take a screenshot."""

    def __init__(self, exe: str) -> None:
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            port = sk.getsockname()[1]
        self.proc = subprocess.Popen([exe, *FLAGS[:5], f"--remote-debugging-port={port}", "--window-size=1200,1000",
                                      "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while True:
            try:
                pages = [t for t in httpx.get(f"http://127.0.0.1:{port}/json/list").json() if t["type"] == "page"]
                if pages:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "chromium's debugging port did not open"
            time.sleep(0.3)
        self.ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None)
        self.next_id = 0
        self.console: list[str] = []
        self.call("Runtime.enable")

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=120))
            if msg.get("method") == "Runtime.consoleAPICalled":
                self.console.append(" ".join(str(a.get("value", a.get("description", "")))
                                             for a in msg["params"]["args"]))
            elif msg.get("method") == "Runtime.exceptionThrown":
                self.console.append("uncaught " + str(msg["params"]["exceptionDetails"].get("text")))
            if msg.get("id") == self.next_id:
                assert "error" not in msg, msg
                out: dict[str, Any] = msg["result"]
                return out

    def dataset(self) -> dict[str, str]:
        got = self.call("Runtime.evaluate", expression="JSON.stringify(Object.assign({}, document.body.dataset))",
                        returnByValue=True)
        value = got["result"].get("value")
        return dict(json.loads(value)) if isinstance(value, str) else {}

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.ws.close()
        self.proc.terminate()
        self.proc.wait(20)


def _until(pred: object, what: str, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


@pytest.mark.slow  # about 50 s (a 25 s flight at 1x, Chromium's start): make test-slow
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
    with Browser(exe) as browser:
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"{server.url}/missions/{mid}/flights/{fid}/view")
        attrs: dict[str, str] = {}
        deadline = time.monotonic() + 240
        aborted = False
        while time.monotonic() < deadline and attrs.get("state") not in ("ended", "error"):
            time.sleep(1.0)
            attrs = browser.dataset() or attrs
            if not aborted and time.monotonic() > deadline - 90:  # a vehicle its watchdog left holding (a
                aborted = True  # loaded machine): land them all, the monitor follows that to the end too
                httpx.post(f"{server.url}/v1/missions/{mid}/flights/{fid}/abort", json={"action": "land"}, timeout=60)
        shot.write_bytes(base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"]))
        console = browser.console
    assert not [m for m in console if re.search(r"uncaught|error|failed to load", m, re.IGNORECASE)], console
    assert attrs.get("state") == "ended" and "errors" not in attrs, attrs
    assert attrs["vehicles"] == "2", attrs  # one live marker per vehicle of the flight
    moves = dict(kv.split(":") for kv in attrs["moves"].split(","))
    assert set(moves) == {"uav1", "uav2"} and all(int(n) >= 1 for n in moves.values()), attrs
    assert sum(int(n) for n in moves.values()) >= 5 and int(attrs["updates"]) >= 5, attrs
    phases = dict(kv.split(":") for kv in attrs["phases"].split(","))  # as the last event showed them
    final = httpx.get(f"{server.url}/v1/missions/{mid}/flights/{fid}").json()
    assert phases == {u: v["phase"] for u, v in final["vehicles"].items()} == {"uav1": "landed", "uav2": "landed"}
    flown = dict(kv.split(":") for kv in attrs["flown"].split(","))
    assert all(int(n) > 10 for n in flown.values()), attrs
    assert shot.is_file() and shot.stat().st_size > 50_000  # drawn plots, not a blank page
    assert final["state"] in ("done", "aborted"), final["state"]
