"""The upload of a terrain-frame mission serves the vehicle's TERRAIN_REQUESTs from the mission's DEM on its own link,
and writes nothing before the vehicle reports terrain data at every terrain-frame item.

The mock ArduPilot (sitl_mocks) has no AP_Terrain: as it is, it never answers TERRAIN_CHECK, so the upload refuses
it. ``ApTerrain`` puts AP_Terrain's side of the protocol in front of it (as ArduCopter 4.7 SITL behaves in
tests/sitl/test_flight_terrain.py): TERRAIN_REQUEST only once the GCS asked for the stream, a TERRAIN_REPORT with
``spacing`` 0 and blocks ``pending`` until the grid at the checked position has come complete.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np

from gcs.mavlink.altitude import TERRAIN_FRAME
from gcs.mavlink.builder import BuildOptions
from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
from gcs.mavlink.terrain_data import BLOCKS_EAST, BLOCKS_NORTH, MAV_CMD_SET_MESSAGE_INTERVAL, TERRAIN_REQUEST_ID
from gcs.mavlink.transport import GCS_COMPONENT_ID, GCS_SYSTEM_ID, MemoryTransport, Message, mavlink2
from gcs.mavlink.upload import (
    PymavlinkBackend,
    UploadOptions,
    UploadResult,
    UploadState,
    VehicleLink,
    plans_for,
    upload_vehicle,
)
from planner.model import Mission
from sitl_mocks.vehicle import MockVehicle
from sitl_mocks.wire import QueuePort
from tests.gcs.test_terrain import ridge
from tests.gcs.test_terrain_frame import ridge_mission
from tests.support.links import held
from tests.support.plans import home_of, straight_plan

SPACING = 30  # metres between the vehicle's terrain grid points
ALL_BLOCKS = BLOCKS_NORTH * BLOCKS_EAST
OPTIONS = UploadOptions(build=BuildOptions(altitude_frame=AltitudeFrame.AMSL), fence=False, rally=False,
                        ceiling=False)


class _Out:
    def __init__(self, port: QueuePort) -> None:
        self.port = port

    def write(self, data: bytes) -> None:
        self.port.write(data)


class ApTerrain:
    """The mock vehicle's port with AP_Terrain in front: terrain messages from the GCS are handled here, the rest
    reach the mock. One grid per checked position (its south-west corner), 7 x 8 blocks of 4 x 4 points."""

    def __init__(self, port: QueuePort, system_id: int) -> None:
        self.port = port
        self.mav = mavlink2.MAVLink(_Out(port), srcSystem=system_id, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.streaming = False
        self.blocks: dict[tuple[int, int], dict[int, list[int]]] = {}

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def read(self, timeout: float) -> bytes | None:
        data = self.port.read(timeout)
        if data is None:
            return None
        msgs = [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return None if msgs and all(self._handled(m) for m in msgs) else data

    def close(self) -> None:
        self.port.close()

    def _handled(self, msg: Message) -> bool:
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and msg.param1 == TERRAIN_REQUEST_ID:
            self.streaming = True
            self.mav.send(mavlink2.MAVLink_command_ack_message(MAV_CMD_SET_MESSAGE_INTERVAL, 0))
        elif kind == "TERRAIN_CHECK":
            got = self.blocks.setdefault((msg.lat, msg.lon), {})
            missing = sum(1 << b for b in range(ALL_BLOCKS) if b not in got)
            if missing and self.streaming:
                self.mav.send(mavlink2.MAVLink_terrain_request_message(msg.lat, msg.lon, SPACING, missing))
            ready = not missing
            self.mav.send(mavlink2.MAVLink_terrain_report_message(
                msg.lat, msg.lon, SPACING if ready else 0, float(got[0][0]) if ready else 0.0, 0.0,
                0 if ready else ALL_BLOCKS - len(got), len(got)))
        elif kind == "TERRAIN_DATA":
            self.blocks.setdefault((msg.lat, msg.lon), {})[msg.gridbit] = list(msg.data)
        else:
            return False
        return True


def terrain_vehicle(mission: Mission, with_terrain: bool) -> tuple[MemoryTransport, MockVehicle, ApTerrain | None]:
    """A GCS transport to a mock ArduPilot at the depot, with or without AP_Terrain in front of it."""
    to_vehicle: queue.Queue[bytes] = queue.Queue()
    to_gcs: queue.Queue[bytes] = queue.Queue()
    gcs = MemoryTransport(to_gcs, to_vehicle, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    port = QueuePort(inbox=to_vehicle, outbox=to_gcs)
    terrain = ApTerrain(port, 1) if with_terrain else None
    vehicle = MockVehicle(terrain or port, 1, "ardupilot", home=home_of(mission), boot_time=0.2)
    return gcs, vehicle, terrain


def upload(mission: Mission, gcs: MemoryTransport, options: UploadOptions = OPTIONS
           ) -> tuple[UploadResult, set[tuple[int, int]]]:
    """The upload's result and the positions (lat, lon e7) of its terrain-frame items."""
    plan = straight_plan(mission, {"u1": ["a", "b"]}, cruise_altitude=90.0)
    plans = plans_for(plan, mission, "u1", "ardupilot", options)
    assert plans.terrain is not None
    backend = PymavlinkBackend(VehicleLink("memory://", "ardupilot"), threading.Event(), gcs)
    terrain_items = {(it.x, it.y) for it in plans.built.items if it.frame == TERRAIN_FRAME}
    return upload_vehicle(plans, backend, options), terrain_items


def test_the_upload_serves_the_dem_until_the_vehicle_has_it_then_writes_the_terrain_frame(tmp_path: Path) -> None:
    mission = ridge_mission(tmp_path)
    gcs, vehicle, terrain = terrain_vehicle(mission, with_terrain=True)
    assert terrain is not None
    with vehicle:
        result, item_positions = upload(mission, gcs)
    assert result.ok, result.error
    # ArduCopter stores the terrain frame without _INT (MAV_FRAME_GLOBAL_TERRAIN_ALT, 10), as the mock does
    assert item_positions and item_positions == {(it.x, it.y) for it in held(vehicle) if it.frame == 10}
    assert terrain.streaming and set(terrain.blocks) == item_positions  # checked at every terrain-frame item
    frame = LocalFrame.of(mission.origin)
    for (lat_e7, lon_e7), blocks in terrain.blocks.items():
        assert sorted(blocks) == list(range(ALL_BLOCKS))  # every block the vehicle asked for was sent
        local = frame.to_local(np.array([lat_e7 * 1e-7, lon_e7 * 1e-7, 0.0]))
        ground = float(ridge(local[0], local[1]))  # the surface the DEM was written from
        assert ground - 0.5 <= blocks[0][0] <= ground + 2.0  # rounded up, never below the DEM
    notes = " ".join(result.notes)
    assert f"answered with {len(item_positions) * ALL_BLOCKS} TERRAIN_DATA blocks" in notes


def test_a_vehicle_without_terrain_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    """The mock as it is (no AP_Terrain): it never answers TERRAIN_CHECK, so the terrain frame is refused and the
    vehicle keeps what it held (a fresh ArduPilot's home-only mission)."""
    mission = ridge_mission(tmp_path)
    gcs, vehicle, _ = terrain_vehicle(mission, with_terrain=False)
    options = UploadOptions(build=OPTIONS.build, fence=False, rally=False, ceiling=False, terrain_timeout=1.5)
    with vehicle:
        before = held(vehicle)
        result, _ = upload(mission, gcs, options)
        assert held(vehicle) == before and len(before) == 1
    assert result.state is UploadState.REFUSED and result.items_sent == 0
    assert "terrain frame refused" in (result.error or "") and "does not answer TERRAIN_CHECK" in (result.error or "")


def test_a_mission_without_the_terrain_frame_gets_no_server(tmp_path: Path) -> None:
    mission = ridge_mission(tmp_path, upload_frame="default")
    plan = straight_plan(mission, {"u1": ["a", "b"]}, cruise_altitude=90.0)
    assert plans_for(plan, mission, "u1", "ardupilot", OPTIONS).terrain is None


def test_the_mavsdk_backend_is_refused_the_terrain_frame(tmp_path: Path) -> None:
    """MAVSDK owns its link: the GCS cannot answer TERRAIN_REQUEST there, so it says so instead of uploading."""
    from gcs.mavlink.upload import _VehicleRun

    mission = ridge_mission(tmp_path)
    plan = straight_plan(mission, {"u1": ["a"]}, cruise_altitude=90.0)
    plans = plans_for(plan, mission, "u1", "ardupilot", OPTIONS)

    class NotPymavlink:
        pass

    run = _VehicleRun(plans, NotPymavlink(), OPTIONS, None)  # type: ignore[arg-type]
    assert not run.terrain_ready() and run.result.state is UploadState.REFUSED
    assert "pymavlink links only" in (run.result.error or "")
