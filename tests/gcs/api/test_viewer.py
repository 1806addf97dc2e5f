"""The 3D viewer in headless Chromium: loads with no console errors, one trajectory trace per UAV,
and a screenshot saved under artifacts/ (plotly.js is served by the service, nothing from the internet)."""

from __future__ import annotations

import re
import shutil
import subprocess
import time
import warnings
from pathlib import Path

import httpx
import pytest

from tests.gcs.api.helpers import demo_mission
from tests.gcs.api.support import LiveServer

ARTIFACTS = Path(__file__).resolve().parents[3] / "artifacts"
FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--no-first-run", "--virtual-time-budget=10000"]


def chromium_or_skip() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        msg = "CHROMIUM NOT INSTALLED (`make install-chromium` / apt-get install chromium): viewer test SKIPPED"
        warnings.warn(msg, pytest.PytestWarning, stacklevel=2)
        pytest.skip(msg)
    return exe


def _planned(server: LiveServer) -> str:
    mid: str = httpx.post(f"{server.url}/v1/missions", json=demo_mission()).json()["id"]
    deadline = time.monotonic() + 30
    while httpx.get(f"{server.url}/v1/missions/{mid}").json()["status"] != "done":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    return mid


def test_viewer_page_in_headless_chromium(live_server: LiveServer) -> None:
    exe = chromium_or_skip()
    mid = _planned(live_server)
    url = f"{live_server.url}/missions/{mid}/view"
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "viewer.png"
    shot.unlink(missing_ok=True)
    run = subprocess.run([exe, *FLAGS, "--enable-logging=stderr", "--v=0", "--window-size=1400,1100",
                          f"--screenshot={shot}", "--dump-dom", url], capture_output=True, text=True, timeout=120)
    console = [ln for ln in run.stderr.splitlines() if "CONSOLE" in ln]
    bad = [ln for ln in console if re.search(r"uncaught|error|failed to load", ln, re.IGNORECASE)]
    assert not bad, bad
    assert shot.is_file() and shot.stat().st_size > 50_000  # a drawn scene, not a blank page
    dom = run.stdout
    body = re.search(r"<body[^>]*>", dom)
    assert body is not None, dom[:500]
    attrs = dict(re.findall(r'data-([a-z]+)="([^"]*)"', body.group(0)))
    assert attrs.get("state") == "ready", attrs
    assert "errors" not in attrs, attrs
    assert int(attrs["trajectories"]) == len(demo_mission()["fleet"])


def test_viewer_assets_are_local(live_server: LiveServer) -> None:
    mid = _planned(live_server)
    page = httpx.get(f"{live_server.url}/missions/{mid}/view")
    assert page.status_code == 200 and "default-src 'none'" in page.headers["content-security-policy"]
    srcs = re.findall(r'src="([^"]+)"', page.text)
    assert srcs and all(s.startswith("/static/") for s in srcs)
    js = httpx.get(f"{live_server.url}/static/plotly.min.js")
    assert js.status_code == 200 and len(js.content) > 1_000_000
    fig = httpx.get(f"{live_server.url}/v1/missions/{mid}/figure").json()
    kinds = [t.get("meta", {}).get("kind") for t in fig["scene"]["data"]]
    n = len(demo_mission()["fleet"])
    assert kinds.count("trajectory") == kinds.count("route") == kinds.count("marker") == n
    assert kinds.count("obstacles") == 1 and len(fig["scene"]["frames"]) > 10
    assert {t["meta"]["uav"] for t in fig["gantt"]["data"]} == set(fig["uavs"])
