"""The mock's fault injection on its own: the byte-level link faults and the vehicle-level stall."""

from __future__ import annotations

import queue
import time

import pytest

from gcs.mavlink.items import MissionItem, compare_plans
from gcs.mavlink.protocol import LinkTiming, MissionClient, MissionProtocolError
from sitl_mocks.faults import Faults, FaultyPort
from sitl_mocks.wire import QueuePort
from tests.support.links import held, memory_vehicle


def _port(faults: Faults) -> tuple[FaultyPort, queue.Queue[bytes], queue.Queue[bytes]]:
    inbox: queue.Queue[bytes] = queue.Queue()
    outbox: queue.Queue[bytes] = queue.Queue()
    return FaultyPort(QueuePort(inbox, outbox), faults), inbox, outbox


def _drain(q: queue.Queue[bytes]) -> list[bytes]:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


def test_loss_duplication_and_reordering_act_on_whole_chunks() -> None:
    lossy, _, out = _port(Faults(loss=1.0))
    for k in range(20):
        lossy.write(bytes([k]))
    assert _drain(out) == []
    dup, _, out = _port(Faults(duplicate=1.0))
    dup.write(b"a")
    assert _drain(out) == [b"a", b"a"]
    swapped, _, out = _port(Faults(reorder=1.0))
    swapped.write(b"1")
    swapped.write(b"2")
    assert _drain(out) == [b"2", b"1"]


def test_delay_holds_incoming_chunks_until_due() -> None:
    port, inbox, _ = _port(Faults(delay=0.2))
    inbox.put(b"x")
    t0 = time.monotonic()
    assert port.read(0.05) is None
    assert port.read(1.0) == b"x"
    assert time.monotonic() - t0 >= 0.19


def test_faults_name_a_bad_probability() -> None:
    with pytest.raises(ValueError, match=r"faults.loss must be a probability"):
        Faults(loss=1.5)


def _waypoints(n: int) -> list[MissionItem]:
    return [MissionItem(seq=k, frame=6, command=16, x=473977420 + 97 * k, y=85455940, z=10.0 + k) for k in range(n)]


def test_a_short_stall_mid_upload_delays_it_and_it_still_verifies() -> None:
    gcs, vehicle = memory_vehicle("px4", 1, boot_time=0.0, faults=Faults(stall_at_item=5, stall_for=0.6))
    vehicle.start()
    client = MissionClient(gcs, 1, timing=LinkTiming(timeout=0.5, item_timeout=0.3, retries=5))
    try:
        client.wait_heartbeat(5.0)
        items = _waypoints(12)
        t0 = time.monotonic()
        client.upload(items)
        assert time.monotonic() - t0 >= 0.55  # it waited out the stall
        assert compare_plans(items, client.download(), "px4") is None
        assert any(e.startswith("stalled at item 5") for _, e in vehicle.events)
    finally:
        vehicle.stop()


def test_a_stall_longer_than_the_retries_fails_and_keeps_the_old_mission() -> None:
    gcs, vehicle = memory_vehicle("px4", 1, boot_time=0.0)
    vehicle.start()
    client = MissionClient(gcs, 1, timing=LinkTiming(timeout=0.3, item_timeout=0.1, retries=2))
    try:
        client.wait_heartbeat(5.0)
        old = _waypoints(4)
        client.upload(old)
        vehicle.faults.stall_at_item = 2
        vehicle.faults.stall_for = 2.0
        with pytest.raises(MissionProtocolError):
            client.upload(_waypoints(9))
        time.sleep(2.2)
        assert compare_plans(old, held(vehicle), "px4") is None
    finally:
        vehicle.stop()
