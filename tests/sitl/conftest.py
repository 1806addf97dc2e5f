"""Tests against the real autopilots (marker ``sitl``): ArduCopter and PX4 SITL through ``sitl_mocks.sitl``.

They run whenever ``ARDUPILOT_SITL`` / ``PX4_SITL`` name usable builds and are skipped with one loud line
otherwise; with ``REQUIRE_SITL=1`` (CI) a skipped ``sitl`` test fails the run instead. PX4 tests also need
a private network namespace: ``make test-sitl`` runs this directory under ``unshare --net``.
``SITL_SPEEDUP`` (default 5) sets the simulation speed-up. A failing test keeps the SITL working folders
(logs, stdout, the vehicle's own telemetry) under ``artifacts/sitl/<test>/``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.model import Mission, Plan
from planner.pipeline import plan_mission
from planner.scenarios import generate
from sitl_mocks.sitl import Autopilot, SitlFleet, SitlUnavailable, in_private_netns, sitl_build

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "artifacts" / "sitl"
SPEEDUP = float(os.environ.get("SITL_SPEEDUP", "5"))
REQUIRED = os.environ.get("REQUIRE_SITL", "") not in ("", "0")


def unavailable(autopilot: Autopilot) -> str | None:
    """Why SITL tests of ``autopilot`` cannot run here, or None when they can."""
    try:
        sitl_build(autopilot)
    except SitlUnavailable as exc:
        return str(exc)
    if autopilot == "px4" and not in_private_netns():
        return "PX4 needs a private network namespace (run `make test-sitl`, which uses unshare --net)"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.path)).parents:
            item.add_marker(pytest.mark.sitl)


_skipped: dict[str, str] = {}  # autopilot -> why its SITL tests were skipped


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """The one loud line per autopilot whose SITL tests did not run (shown even with -q)."""
    for ap, why in sorted(_skipped.items()):
        verdict = "FAILED (REQUIRE_SITL=1)" if REQUIRED else "SKIPPED"
        terminalreporter.write_line(f"*** SITL {ap.upper()} TESTS {verdict}: {why} ***", red=True, bold=True)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"rep_{report.when}", report)
    # an expected failure (a target recorded as not met yet) is reported as skipped too: it did run
    ran = hasattr(report, "wasxfail")
    if REQUIRED and report.skipped and not ran and item.get_closest_marker("sitl") is not None:
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"REQUIRE_SITL=1 but this SITL test was skipped: {reason}"


def need(autopilot: Autopilot) -> None:
    """Skip (with one loud line per autopilot) when the autopilot's SITL cannot run here."""
    why = unavailable(autopilot)
    if why is None:
        return
    _skipped[autopilot] = why
    pytest.skip(f"SITL {autopilot}: {why}")


@pytest.fixture(params=["ardupilot", "px4"])
def autopilot(request: pytest.FixtureRequest) -> Autopilot:
    """Each test that takes it runs once per autopilot (skipped where that SITL is missing)."""
    ap: Autopilot = request.param
    need(ap)
    return ap


FleetFactory = Callable[..., SitlFleet]


@pytest.fixture
def sitl_fleet(request: pytest.FixtureRequest) -> Iterator[FleetFactory]:
    """``sitl_fleet(autopilot, count=1, **SitlFleet kwargs)``: started fleets, stopped after the test.

    Instances default to 1.. (this branch's range); the logs are kept when the test fails.
    """
    fleets: list[SitlFleet] = []
    name = re.sub(r"[^\w.-]+", "_", request.node.name)

    def start(autopilot: Autopilot, count: int = 1, **kwargs: Any) -> SitlFleet:
        need(autopilot)
        kwargs.setdefault("speedup", SPEEDUP)
        kwargs.setdefault("first_instance", 1 + sum(len(f.vehicles) for f in fleets))
        kwargs.setdefault("base_port", 14600 + 20 * len(fleets))
        kwargs.setdefault("artifacts", ARTIFACTS / name)
        fleet = SitlFleet(count, autopilot, **kwargs)
        fleets.append(fleet)
        return fleet.start()

    yield start
    failed = any(getattr(getattr(request.node, f"rep_{w}", None), "failed", False) for w in ("setup", "call"))
    for fleet in fleets:
        fleet.failed = fleet.failed or failed
        fleet.stop()


@pytest.fixture(scope="session")
def city() -> tuple[Mission, Plan]:
    """One UAV, three tasks, 31 obstacles of a 1 km city (gcs scenario --preset paper-3-1 --seed 7)."""
    mission = generate("paper-3-1", 7)
    assert len(mission.obstacles) == 31 and len(mission.tasks) == 3 and len(mission.fleet) == 1
    return mission, plan_mission(mission, mission.planner)
