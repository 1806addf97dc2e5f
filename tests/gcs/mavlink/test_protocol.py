"""The protocol client against the mock vehicles: round trips, NACKs, limits, drops, reboots, cancel, signing."""

from __future__ import annotations

import dataclasses
import os
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mavlink.items import MissionItem, MissionType, compare_plans
from gcs.mavlink.protocol import FailureKind, LinkTiming, MissionClient, MissionProtocolError
from gcs.mavlink.transport import mavlink2, memory_pair, parse_url
from gcs.mavlink.upload import (
    PymavlinkBackend,
    UploadOptions,
    UploadState,
    VehicleLink,
    VehicleProgress,
    plans_for,
    upload_and_verify,
    upload_fleet,
    upload_vehicle,
)
from planner.model import Mission, Plan
from sitl_mocks.faults import Faults
from sitl_mocks.fleet import MockFleet
from sitl_mocks.items import Item
from sitl_mocks.vehicle import MockVehicle
from tests.support.links import held, memory_vehicle, vehicle_links

FAST = LinkTiming(timeout=0.3, item_timeout=0.05, retries=5)


def waypoints(n: int, z0: float = 10.0) -> list[MissionItem]:
    return [MissionItem(seq=k, frame=6, command=16, param1=float(k % 4), x=473977420 + 97 * k, y=85455940 - 13 * k,
                        z=z0 + 0.37 * k) for k in range(n)]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_fleet_round_trip_mission_fence_rally_over_udp(plan: Plan, mission: Mission, home: tuple[float, float, float],
                                                        autopilot: str) -> None:
    with MockFleet(2, autopilot, home=home) as fleet:  # type: ignore[arg-type]
        links = vehicle_links(fleet, ["uav1", "uav2"])
        results = upload_fleet(plan, mission, links)
        for k, (uav, r) in enumerate(results.items()):
            assert r.state is UploadState.VERIFIED, r.error
            assert r.items_verified == r.items_sent == r.mission_items + r.fence_items + r.rally_items
            assert r.fence_items >= 5 and r.rally_items == 1
            vp = plans_for(plan, mission, uav, autopilot, UploadOptions())  # type: ignore[arg-type]
            vehicle = fleet.vehicles[k]
            assert compare_plans(vp.built.items, held(vehicle, 0), autopilot) is None
            assert compare_plans(vp.fence, held(vehicle, 1), autopilot) is None
            assert compare_plans(vp.rally, held(vehicle, 2), autopilot) is None
        if autopilot == "ardupilot":
            assert held(fleet.vehicles[0], 0)[0].frame == 0  # home at seq 0
            assert held(fleet.vehicles[0], 1)[0].frame == 0  # fence items stored in GLOBAL


def test_tcp_links(plan: Plan, mission: Mission, home: tuple[float, float, float]) -> None:
    with MockFleet(2, "px4", home=home, link="tcp") as fleet:
        assert all(url.startswith("tcpout://") for url in fleet.urls)
        results = upload_fleet(plan, mission, vehicle_links(fleet, ["uav1", "uav2"]))
    assert all(r.ok for r in results.values()), {k: r.error for k, r in results.items()}
    assert results["uav1"].ceiling == ("GF_MAX_VER_DIST", 300.0)


def _client(vehicle_kwargs: dict[str, object], timing: LinkTiming = FAST) -> tuple[MissionClient, MockVehicle]:
    gcs, vehicle = memory_vehicle(system_id=1, boot_time=0.0, item_timeout=0.05, **vehicle_kwargs)
    vehicle.start()
    client = MissionClient(gcs, 1, timing=timing)
    client.wait_heartbeat(5.0)
    return client, vehicle


@pytest.mark.parametrize(("code", "words"), [(6, "param1 is invalid"), (2, "frame not supported"),
                                             (14, "denies"), (1, "generic error")])
def test_nack_codes_become_clear_errors_and_keep_the_old_mission(code: int, words: str) -> None:
    client, vehicle = _client({"faults": Faults(nack_items={}), "personality": "px4"})
    try:
        old = waypoints(8)
        client.upload(old)
        vehicle.faults.nack_items[5] = code
        with pytest.raises(MissionProtocolError) as err:
            client.upload(waypoints(12, z0=50))
        assert err.value.kind is FailureKind.NACK and err.value.code == code
        assert words in str(err.value)
        assert compare_plans(old, held(vehicle), "px4") is None
    finally:
        vehicle.stop()


def test_item_limit_is_refused_as_too_large() -> None:
    client, vehicle = _client({"faults": Faults(item_limit=20)})
    try:
        with pytest.raises(MissionProtocolError) as err:
            client.upload(waypoints(21))
        assert err.value.kind is FailureKind.TOO_LARGE and "too large" in str(err.value)
        client.upload(waypoints(20))
    finally:
        vehicle.stop()


def test_spline_waypoints_are_unsupported_on_px4() -> None:
    client, vehicle = _client({"personality": "px4"})
    try:
        items = [MissionItem(seq=0, frame=6, command=82, x=1, y=1, z=5)]
        with pytest.raises(MissionProtocolError, match="command not supported"):
            client.upload(items)
    finally:
        vehicle.stop()


def test_short_connection_drop_mid_transfer_recovers() -> None:
    client, vehicle = _client({"faults": Faults(drop_at_item=30, drop_for=0.15)},
                              LinkTiming(timeout=0.3, item_timeout=0.05, retries=8))
    try:
        items = waypoints(60)
        client.upload(items)
        assert compare_plans(items, client.download(), "px4") is None
    finally:
        vehicle.stop()


@pytest.mark.parametrize("fault", [Faults(drop_at_item=30, drop_for=3.0), Faults(reboot_at_item=30)])
def test_long_drop_or_reboot_fails_cleanly_and_keeps_the_old_mission(fault: Faults) -> None:
    drop, reboot = fault.drop_at_item, fault.reboot_at_item
    client, vehicle = _client({"faults": fault})
    try:
        vehicle.faults.drop_at_item, vehicle.faults.reboot_at_item = None, None
        old = waypoints(40)
        client.upload(old)
        vehicle.faults.drop_at_item, vehicle.faults.reboot_at_item = drop, reboot
        with pytest.raises(MissionProtocolError) as err:
            client.upload(waypoints(60, z0=80))
        assert err.value.kind is FailureKind.TIMEOUT and "no answer" in str(err.value)
        assert compare_plans(old, held(vehicle), "px4") is None
    finally:
        vehicle.stop()


def test_cancel_mid_upload_leaves_the_old_mission() -> None:
    client, vehicle = _client({})
    try:
        old = waypoints(10)
        client.upload(old)

        def progress(done: int, total: int) -> None:
            if done >= 20:
                client.cancel.set()

        with pytest.raises(MissionProtocolError) as err:
            client.upload(waypoints(100, z0=70), progress=progress)
        assert err.value.kind is FailureKind.CANCELLED
        assert compare_plans(old, held(vehicle), "px4") is None
    finally:
        vehicle.stop()


def test_clear_and_set_current() -> None:
    client, vehicle = _client({})
    try:
        client.upload(waypoints(5))
        client.set_current(3)
        assert vehicle.current == 3
        with pytest.raises(MissionProtocolError):
            client.set_current(9)
        client.clear(MissionType.MISSION)
        assert held(vehicle) == [] and client.download() == []
    finally:
        vehicle.stop()


class _ScriptedVehicle(threading.Thread):
    """A vehicle that asks for items in a nasty order: duplicates, a jump back, one far ahead."""

    def __init__(self, transport: object, n: int) -> None:
        super().__init__(daemon=True)
        self.t, self.n, self.got = transport, n, {}  # type: ignore[var-annotated]

    def ask(self, seq: int) -> None:
        self.t.send(mavlink2.MAVLink_mission_request_int_message(255, 190, seq, 0))  # type: ignore[attr-defined]

    def run(self) -> None:
        hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        while True:
            self.t.send(hb)  # type: ignore[attr-defined]
            msg = self.t.recv(0.05)  # type: ignore[attr-defined]
            if msg is not None and msg.get_type() == "MISSION_COUNT":
                break
        order = [0, 0, 1, 1, 0, 2, 7, 3, 4, 2, 5, 6]  # 7 is ahead of the transfer: must be ignored
        for seq in order:
            self.ask(seq)
            while True:
                msg = self.t.recv(0.5)  # type: ignore[attr-defined]
                if msg is None:
                    break
                if msg.get_type() == "MISSION_ITEM_INT":
                    self.got.setdefault(msg.seq, msg.z)
                    break
        self.ask(7)
        while (msg := self.t.recv(0.5)) is not None:  # type: ignore[attr-defined]
            if msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 7:
                self.got[7] = msg.z
                break
        self.t.send(mavlink2.MAVLink_mission_ack_message(255, 190, 0, 0))  # type: ignore[attr-defined]


def test_duplicate_and_out_of_sequence_requests_are_handled() -> None:
    gcs, veh = memory_pair()
    items = waypoints(8)
    vehicle = _ScriptedVehicle(veh, len(items))
    vehicle.start()
    client = MissionClient(gcs, 1, timing=LinkTiming(0.5, 0.3, 3))
    client.wait_heartbeat(5.0, ready=True)
    client.upload(items)
    vehicle.join(timeout=5)
    assert sorted(vehicle.got) == list(range(8))
    assert all(abs(vehicle.got[k] - items[k].z) < 1e-4 for k in range(8))


def test_a_vehicle_that_corrupts_its_storage_is_never_reported_verified(
        plan: Plan, mission: Mission, home: tuple[float, float, float]) -> None:
    gcs, vehicle = memory_vehicle("px4", 1, boot_time=0.0, home=home)
    original = vehicle._store

    def corrupt(item: Item, seq: int) -> Item:
        stored = original(item, seq)
        return dataclasses.replace(stored, z=stored.z + 0.5) if seq == 3 else stored

    vehicle._store = corrupt  # type: ignore[method-assign]
    vehicle.start()
    try:
        link = VehicleLink("udpout://127.0.0.1:9", "px4", timing=FAST)
        vp = plans_for(plan, mission, "uav1", "px4", UploadOptions())
        r = upload_vehicle(vp, PymavlinkBackend(link, threading.Event(), gcs), UploadOptions())
        assert r.state is UploadState.MISMATCH and "item 3 differs" in (r.error or "")
        assert r.items_verified == 0
    finally:
        vehicle.stop()


def test_one_failing_vehicle_never_spoils_the_others(plan: Plan, mission: Mission,
                                                      home: tuple[float, float, float]) -> None:
    faults = [Faults(), Faults(nack_items={2: 3}), Faults()]
    uav_plan = plan.uavs[0]
    fleet_plan = Plan.model_validate({**plan.model_dump(by_alias=True), "uavs": [
        {**uav_plan.model_dump(by_alias=True), "uav": u} for u in ("uav1", "uav2", "uav3")]})
    fleet_mission = Mission.model_validate({**mission.model_dump(by_alias=True), "fleet": [
        {**mission.fleet[0].model_dump(), "id": u} for u in ("uav1", "uav2", "uav3")]})
    seen: dict[str, set[str]] = {}

    def progress(uav: str, p: VehicleProgress) -> None:
        seen.setdefault(uav, set()).add(p.phase)

    with MockFleet(3, "px4", faults=faults, home=home) as fleet:
        links = vehicle_links(fleet, ["uav1", "uav2", "uav3"], timing=FAST)
        links["uav4"] = VehicleLink("udpout://127.0.0.1:9", "px4", system_id=9, timing=FAST)
        fleet_plan.uavs.append(fleet_plan.uavs[0].model_copy(update={"uav": "uav4"}))
        fleet_mission.fleet.append(fleet_mission.fleet[0].model_copy(update={"id": "uav4"}))
        results = upload_fleet(fleet_plan, fleet_mission, links, UploadOptions(connect_timeout=1.5), progress)
    assert results["uav1"].ok and results["uav3"].ok
    assert results["uav2"].state is UploadState.FAILED and "command not supported" in (results["uav2"].error or "")
    assert results["uav4"].state is UploadState.NO_LINK and "heartbeat" in (results["uav4"].error or "")
    assert {"connecting", "mission upload", "mission verify", "fence verify", "verified"} <= seen["uav1"]


def test_signing_accepts_only_the_right_key(plan: Plan, mission: Mission, home: tuple[float, float, float]) -> None:
    key = os.urandom(32)
    with MockFleet(2, "px4", home=home, signing_keys=[key, key]) as fleet:
        links = vehicle_links(fleet, ["uav1", "uav2"], timing=FAST, signing_keys=[key, os.urandom(32)])
        results = upload_fleet(plan, mission, links, UploadOptions(connect_timeout=1.5))
    assert results["uav1"].ok, results["uav1"].error
    assert results["uav2"].state is UploadState.NO_LINK


@pytest.mark.parametrize(("url", "scheme", "port"), [
    ("udpin://127.0.0.1:14540", "udpin", 14540), ("udpout://10.0.0.2:14550", "udpout", 14550),
    ("tcp://127.0.0.1:5760", "tcpout", 5760), ("tcpout://localhost:5762", "tcpout", 5762)])
def test_parse_url(url: str, scheme: str, port: int) -> None:
    parsed = parse_url(url)
    assert (parsed.scheme, parsed.port) == (scheme, port)


def test_parse_serial_and_bad_urls() -> None:
    s = parse_url("serial:///dev/ttyUSB0:921600")
    assert (s.device, s.baud) == ("/dev/ttyUSB0", 921600)
    for bad in ("127.0.0.1:14540", "ftp://x:1", "udpin://127.0.0.1", "udpin://h:99999", "serial://dev"):
        with pytest.raises(ValueError, match="connection URL"):
            parse_url(bad)


def test_mock_transport_scripted_vehicle() -> None:
    """httpx-style MockTransport: a hand-written vehicle that refuses every upload with NO_SPACE."""
    from gcs.mavlink.transport import MockTransport

    def vehicle(msg: object) -> list[object]:
        if msg.get_type() == "MISSION_COUNT":  # type: ignore[attr-defined]
            return [mavlink2.MAVLink_mission_ack_message(255, 190, 4, msg.mission_type)]  # type: ignore[attr-defined]
        if msg.get_type() == "HEARTBEAT":  # type: ignore[attr-defined]
            return [mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)]
        return []

    client = MissionClient(MockTransport(vehicle), 1, timing=FAST)
    client.wait_heartbeat(2.0)
    with pytest.raises(MissionProtocolError, match="no space") as err:
        client.upload(waypoints(3), MissionType.FENCE)
    assert err.value.kind is FailureKind.TOO_LARGE and "fence" in str(err.value)


@settings(max_examples=12, deadline=None)
@given(n=st.integers(0, 25), loss=st.floats(0.0, 0.3), dup=st.floats(0.0, 0.3), seed=st.integers(0, 10_000),
       autopilot=st.sampled_from(["px4", "ardupilot"]))
def test_any_link_any_size_verified_or_old_plan_intact(n: int, loss: float, dup: float, seed: int,
                                                       autopilot: str) -> None:
    faults = Faults(loss=loss, duplicate=dup, reorder=dup, seed=seed)
    gcs, vehicle = memory_vehicle(autopilot, 1, faults=faults, boot_time=0.0, item_timeout=0.01,  # type: ignore[arg-type]
                                  item_retries=8)
    vehicle.start()
    client = MissionClient(gcs, 1, timing=LinkTiming(0.05, 0.01, 8))
    try:
        client.wait_heartbeat(5.0)
        old = held(vehicle)
        new = waypoints(n, z0=33.0)
        backend = PymavlinkBackend(VehicleLink("udpout://127.0.0.1:9", autopilot), threading.Event(), gcs)  # type: ignore[arg-type]
        backend.client = client
        try:
            diff = upload_and_verify(backend, new, MissionType.MISSION, autopilot)  # type: ignore[arg-type]
        except MissionProtocolError as exc:
            assert str(exc)
            kept = held(vehicle)
            # never a partial or mixed plan: the old one, or (accepted, not readable back) the whole new one
            assert compare_plans(old, kept, autopilot) is None or (  # type: ignore[arg-type]
                "accepted" in str(exc) and compare_plans(new, kept, autopilot) is None)  # type: ignore[arg-type]
            return
        assert diff is None
        assert compare_plans(new, held(vehicle), autopilot) is None
    finally:
        vehicle.stop()
