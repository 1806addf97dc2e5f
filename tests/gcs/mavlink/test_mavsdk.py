"""Against a real third-party implementation: MAVSDK 4.x as the vehicle (MissionRawServer), MAVSDK as the
GCS backend uploading to the mock, and MAVSDK's QGC .plan import reading our export."""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Iterator
from dataclasses import replace

import pytest

from gcs.mavlink.export import export_plan
from gcs.mavlink.items import MissionItem, MissionType, compare_plans
from gcs.mavlink.mavsdk_backend import from_mavsdk, route_mavsdk_logs
from gcs.mavlink.protocol import LinkTiming, MissionClient
from gcs.mavlink.transport import open_transport
from gcs.mavlink.upload import UploadOptions, UploadState, plans_for, upload_fleet
from planner.model import Mission, Plan
from sitl_mocks.fleet import MockFleet
from tests.support.links import vehicle_links

mavsdk = pytest.importorskip("mavsdk")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture
def mavsdk_vehicle() -> Iterator[int]:
    """MAVSDK's MissionRawServer as an autopilot (sysid 1, compid 1) listening on a free UDP port."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw_server import MissionRawServer

    route_mavsdk_logs()
    port = free_udp_port()
    vehicle = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    server = MissionRawServer(vehicle.server_component())
    assert vehicle.add_any_connection(f"udpin://127.0.0.1:{port}") == 0
    yield port
    server.destroy()
    vehicle.destroy()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_round_trip_against_mavsdk_as_the_vehicle(mavsdk_vehicle: int, plan: Plan, mission: Mission,
                                                  autopilot: str) -> None:
    """Our builder's items for either personality survive MAVSDK's vehicle side unchanged."""
    vp = plans_for(plan, mission, "uav1", autopilot, UploadOptions())  # type: ignore[arg-type]
    transport = open_transport(f"udpout://127.0.0.1:{mavsdk_vehicle}")
    try:
        client = MissionClient(transport, 1, timing=LinkTiming())
        client.wait_heartbeat(10.0)
        for mtype, items in ((MissionType.MISSION, vp.built.items), (MissionType.FENCE, vp.fence),
                             (MissionType.RALLY, vp.rally)):
            client.upload(items, mtype)
            back = client.download(mtype)
            # MAVSDK stores items as sent: every field must come back, so compare without any rules
            assert compare_plans(items, back, "px4") is None
            assert all(b.mission_type == mtype for b in back)
        assert math.isnan(back[0].param4) or mtype == MissionType.RALLY
    finally:
        transport.close()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_backend_uploads_to_the_mock(plan: Plan, mission: Mission, home: tuple[float, float, float],
                                            autopilot: str) -> None:
    with MockFleet(2, autopilot, home=home) as fleet:  # type: ignore[arg-type]
        links = vehicle_links(fleet, ["uav1", "uav2"], backend="mavsdk")
        results = upload_fleet(plan, mission, links)
        for k, (uav, r) in enumerate(results.items()):
            assert r.state is UploadState.VERIFIED, r.error
            vp = plans_for(plan, mission, uav, autopilot, UploadOptions())  # type: ignore[arg-type]
            assert compare_plans(vp.built.items, fleet.vehicles[k].stored(0), autopilot) is None  # type: ignore[arg-type]
            assert compare_plans(vp.fence, fleet.vehicles[k].stored(1), autopilot) is None  # type: ignore[arg-type]


_QGC = {6: 3, 5: 0}


def _as_qgc(items: list[MissionItem]) -> list[MissionItem]:
    """Our items with the frames a .plan file uses (GLOBAL_RELATIVE_ALT / GLOBAL for the _INT twins)."""
    return [replace(it, frame=_QGC.get(it.frame, it.frame)) for it in items]


@pytest.mark.parametrize(("uav", "autopilot"), [("uav1", "px4"), ("uav2", "ardupilot")])
def test_qgc_plan_reimported_by_mavsdk_gives_the_same_items(plan: Plan, mission: Mission,
                                                            home: tuple[float, float, float], uav: str,
                                                            autopilot: str) -> None:
    """Each UAV's .plan read back by MAVSDK (which adds home at seq 0 itself when it talks to ArduPilot)."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw

    route_mavsdk_logs()
    text = export_plan(plan, mission, "qgc-plan", uav=uav)
    doc = json.loads(text)
    assert doc["mission"]["plannedHomePosition"][2] == pytest.approx(home[2])
    assert doc["mission"]["firmwareType"] == (12 if autopilot == "px4" else 3)
    vp = plans_for(plan, mission, uav, None, UploadOptions())
    assert vp.built.autopilot == autopilot
    with MockFleet(1, autopilot, home=home) as fleet:  # type: ignore[arg-type]
        gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert gcs.add_any_connection(fleet.urls[0]) == 0
            system = gcs.first_autopilot(10.0)
            assert system is not None
            imported = MissionRaw(system).import_qgroundcontrol_mission_from_string(text)
            mission_items = [from_mavsdk(r) for r in imported.mission_items]
            fence_items = [from_mavsdk(r) for r in imported.geofence_items]
            rally_items = [from_mavsdk(r) for r in imported.rally_items]
        finally:
            gcs.destroy()
    assert len(mission_items) == len(vp.built.items)
    assert compare_plans(_as_qgc(vp.built.items), mission_items, "px4" if autopilot == "px4" else "ardupilot") is None
    assert compare_plans(_as_qgc(vp.fence), fence_items, "px4") is None
    assert compare_plans(_as_qgc(vp.rally), rally_items, "px4") is None


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_backend_refuses_a_vehicle_away_from_the_depot(plan: Plan, mission: Mission,
                                                              home: tuple[float, float, float], autopilot: str) -> None:
    """The same home-vs-depot check (setting and message) as the pymavlink path, before anything is written."""
    away = (home[0] + 500 / 111_195.0, home[1], home[2])
    with MockFleet(1, autopilot, home=away) as fleet:  # type: ignore[arg-type]
        link = vehicle_links(fleet, ["uav1"], backend="mavsdk")["uav1"]
        before = fleet.vehicles[0].stored(MissionType.MISSION)
        r = upload_fleet(plan, mission, {"uav1": link})["uav1"]
        assert r.state is UploadState.REFUSED and r.items_sent == 0, r
        assert "500 m from the plan's depot (limit 20 m)" in (r.error or "")
        assert fleet.vehicles[0].stored(MissionType.MISSION) == before
        assert upload_fleet(plan, mission, {"uav1": link}, UploadOptions(home_limit=600.0))["uav1"].ok
