"""The GCS's side of a mock vehicle: ``VehicleLink``s from a fleet's URLs, in-process vehicles for unit tests.

The mocks hand out URLs and system ids only; turning them into the GCS's links is done here, with
the GCS's own types, so the mock package never imports the code it tests.
"""

from __future__ import annotations

import queue
from collections.abc import Sequence
from typing import Any, Literal

from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.transport import GCS_COMPONENT_ID, GCS_SYSTEM_ID, MemoryTransport
from gcs.mavlink.upload import VehicleLink
from sitl_mocks.vehicle import MockVehicle, Personality
from sitl_mocks.wire import QueuePort


def vehicle_links(fleet: Any, uavs: Sequence[str] | None = None, timing: LinkTiming | None = None,
                  backend: Literal["pymavlink", "mavsdk"] = "pymavlink",
                  signing_keys: Sequence[bytes | None] | None = None) -> dict[str, VehicleLink]:
    """UAV id -> VehicleLink for each vehicle of a ``MockFleet`` / ``ProcessMockFleet`` (uav1, uav2, ... by default)."""
    urls: list[str] = list(fleet.urls)
    names = list(uavs) if uavs is not None else [f"uav{i + 1}" for i in range(len(urls))]
    if len(names) > len(urls):
        raise ValueError(f"{len(names)} UAV ids for {len(urls)} vehicles")
    autopilots: list[Personality] = list(getattr(fleet, "autopilots", None) or [fleet.autopilot] * len(urls))
    keys = list(signing_keys) if signing_keys is not None else [None] * len(names)
    return {
        name: VehicleLink(url, autopilot, backend, sysid, signing_key=key, timing=timing or LinkTiming())
        for name, url, sysid, autopilot, key in zip(names, urls, fleet.system_ids, autopilots, keys, strict=False)
    }


def memory_vehicle(personality: Personality = "px4", system_id: int = 1, **kwargs: Any
                   ) -> tuple[MemoryTransport, MockVehicle]:
    """A GCS transport wired in-process to a (not yet started) mock vehicle; real MAVLink 2 frames between them."""
    to_vehicle: queue.Queue[bytes] = queue.Queue()
    to_gcs: queue.Queue[bytes] = queue.Queue()
    gcs = MemoryTransport(to_gcs, to_vehicle, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    vehicle = MockVehicle(QueuePort(inbox=to_vehicle, outbox=to_gcs), system_id, personality, **kwargs)
    return gcs, vehicle


def held(vehicle: MockVehicle, mission_type: int = 0) -> list[MissionItem]:
    """What a mock vehicle holds of one plan type, as the GCS's ``MissionItem``s (the mock keeps its own shape)."""
    return [MissionItem(seq=it.seq, frame=it.frame, command=it.command, current=it.current,
                        autocontinue=it.autocontinue, param1=it.params[0], param2=it.params[1], param3=it.params[2],
                        param4=it.params[3], x=it.x, y=it.y, z=it.z, mission_type=it.mission_type)
            for it in vehicle.stored(mission_type)]
