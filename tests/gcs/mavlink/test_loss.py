"""Uploads over a bad link (20 % loss, duplication, reordering): verified or failed with a reason, never wrong.

Every outcome is checked against what the vehicle really holds: a verified upload must be exactly on
the vehicle; a failed transfer must leave the previous mission intact; a transfer that was accepted
but could not be read back must leave the new mission whole (never a mix or a partial one).
"""

from __future__ import annotations

import threading

import pytest

from gcs.mavlink.items import MissionItem, MissionType, compare_plans
from gcs.mavlink.protocol import LinkTiming, MissionProtocolError
from gcs.mavlink.upload import PymavlinkBackend, VehicleLink, upload_and_verify
from sitl_mocks.faults import Faults
from tests.support.links import held, memory_vehicle

BAD = Faults(loss=0.20, duplicate=0.10, reorder=0.10)
TIMING = LinkTiming(timeout=0.05, item_timeout=0.008, retries=14)


def mission_of(n: int, k: int) -> list[MissionItem]:
    return [MissionItem(seq=s, frame=6, command=16, param1=float((s + k) % 5), x=473977420 + 101 * s + k,
                        y=85455940 + 7 * k, z=10.0 + 0.25 * s + k) for s in range(n)]


def run_uploads(autopilot: str, uploads: int, items: int, seed: int) -> tuple[int, list[str]]:
    faults = Faults(loss=BAD.loss, duplicate=BAD.duplicate, reorder=BAD.reorder, seed=seed)
    gcs, vehicle = memory_vehicle(autopilot, 1, faults=faults, boot_time=0.0, item_timeout=0.008,  # type: ignore[arg-type]
                                  item_retries=14)
    vehicle.start()
    backend = PymavlinkBackend(VehicleLink("udpout://127.0.0.1:9", autopilot, timing=TIMING),  # type: ignore[arg-type]
                               threading.Event(), gcs)
    verified, failures = 0, []
    previous: list[MissionItem] = held(vehicle)  # a fresh ArduPilot holds its home
    try:
        backend.connect(10.0)
        for k in range(uploads):
            new = mission_of(items, k)
            try:
                diff = upload_and_verify(backend, new, MissionType.MISSION, autopilot, 2)  # type: ignore[arg-type]
            except MissionProtocolError as exc:
                failures.append(str(exc))
                kept = held(vehicle)
                if "accepted" in str(exc):  # accepted, not verifiable: the vehicle holds the whole new mission
                    assert compare_plans(new, kept, autopilot) is None  # type: ignore[arg-type]
                    previous = new
                else:
                    assert compare_plans(previous, kept, autopilot) is None, "a failed upload changed the mission"  # type: ignore[arg-type]
                continue
            kept = held(vehicle)
            if diff is None:
                verified += 1
                assert compare_plans(new, kept, autopilot) is None, "reported verified but the vehicle differs"  # type: ignore[arg-type]
                previous = new
            else:
                failures.append(f"mismatch: {diff}")
    finally:
        backend.close()
        vehicle.stop()
    return verified, failures


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_bad_link_short(autopilot: str) -> None:
    verified, failures = run_uploads(autopilot, uploads=3, items=60, seed=7)
    assert verified + len(failures) == 3
    assert verified >= 2, failures


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_bad_link_fifty_uploads_of_300_items(autopilot: str) -> None:
    verified, failures = run_uploads(autopilot, uploads=50, items=300, seed=11)
    assert verified + len(failures) == 50
    assert verified >= 40, failures
    print(f"{autopilot}: {verified}/50 verified; failures: {failures}")
