"""ArduPilot's terrain frame: items above the DEM, TERRAIN_REQUEST answered from it, refusals named.

The terrain-data server is checked against ArduPilot's AP_Terrain layout (TerrainGCS.cpp: block n =
gridbit / 8 north, e = gridbit % 8 east, ``data[4 x + y]`` x spacings north and y east of the block's corner,
Location::offset's flat earth), over a real MAVLink 2 link in memory.
"""

from __future__ import annotations

import copy
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.mavlink.altitude import TERRAIN_FRAME, describe, terrain_frame_refusal, vehicle_terrain_refusal
from gcs.mavlink.builder import BuildOptions, MissionBuildError, build_mission
from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
from gcs.mavlink.terrain_data import LOCATION_SCALING_FACTOR, TerrainServer, blocks_for, offset_e7, terrain_report
from gcs.mavlink.transport import mavlink2, memory_pair
from gcs.terrain import parse_mission_file
from planner.model import Mission
from tests.gcs.test_terrain import dem_mission, geo_task, ridge, write_dem
from tests.support.plans import straight_plan


def ridge_mission(tmp_path: Path, upload_frame: str = "terrain", autopilot: str = "ardupilot") -> Mission:
    dem = write_dem(tmp_path / "ridge.tif", ridge)
    m = dem_mission(dem, [geo_task("a", 200, 40, 30.0), geo_task("b", 420, -60, 25.0)])
    m["terrain"]["upload_frame"] = upload_frame
    m["fleet"] = [{**copy.deepcopy(m["fleet"][0]), "id": "u1", "autopilot": autopilot}]
    report = parse_mission_file(json.dumps(m).encode(), tmp_path / "mission.json")
    assert report.ok and report.mission is not None, [str(p) for p in report.errors]
    mission: Mission = report.mission
    return mission


def test_items_are_written_above_the_dem_in_the_terrain_frame(tmp_path: Path) -> None:
    """Every positional item after home is frame 11 with planned AMSL minus the DEM under it."""
    mission = ridge_mission(tmp_path)
    plan = straight_plan(mission, {"u1": ["a", "b"]}, cruise_altitude=90.0)
    built = build_mission(plan.uavs[0], mission, "ardupilot", BuildOptions(altitude_frame=AltitudeFrame.AMSL))
    amsl = build_mission(plan.uavs[0], mission.model_copy(update={"terrain": mission.terrain.model_copy(  # type: ignore[union-attr]
        update={"upload_frame": "default"})}), "ardupilot", BuildOptions(altitude_frame=AltitudeFrame.AMSL))
    positional = [it for it in built.items if it.seq > 0 and it.frame != 2]
    assert positional and {it.frame for it in positional} == {TERRAIN_FRAME}
    frame = LocalFrame.of(mission.origin)
    for it, ref in zip(positional, [i for i in amsl.items if i.seq > 0 and i.frame != 2], strict=True):
        local = frame.to_local(np.array([it.x * 1e-7, it.y * 1e-7, 0.0]))
        ground_amsl = ridge(local[0], local[1])  # the surface the DEM was written from
        assert it.z == pytest.approx(ref.z - ground_amsl, abs=1.0)  # the DEM resamples the surface
    assert "TERRAIN_ALT_INT" in describe(mission, AltitudeFrame.AMSL, 1500.0)


def test_px4_and_a_flat_mission_are_refused_the_terrain_frame_by_name(tmp_path: Path) -> None:
    mission = ridge_mission(tmp_path)
    why = terrain_frame_refusal(mission, "px4")
    assert why is not None and "PX4" in why and "MAV_FRAME_GLOBAL_TERRAIN_ALT_INT" in why
    plan = straight_plan(mission, {"u1": ["a"]}, cruise_altitude=90.0)
    with pytest.raises(MissionBuildError, match="PX4 does not support"):
        build_mission(plan.uavs[0], mission, "px4", BuildOptions())
    flat = mission.model_copy(update={"terrain": mission.terrain.model_copy(  # type: ignore[union-attr]
        update={"kind": "flat", "grid": None})})
    assert "DEM" in (terrain_frame_refusal(flat, "ardupilot") or "")
    assert terrain_frame_refusal(mission, "ardupilot") is None
    default = mission.model_copy(update={"terrain": mission.terrain.model_copy(  # type: ignore[union-attr]
        update={"upload_frame": "default"})})
    assert terrain_frame_refusal(default, "px4") is None  # not asked for: nothing to refuse


def test_terrain_data_follows_ap_terrains_block_layout() -> None:
    """A ground that encodes its own position: data[4 x + y] is x spacings north, y east of the block."""
    lat0, lon0, spacing = 468_000_000, 98_000_000, 30

    def ground(lat: Any, lon: Any) -> Any:  # metres north / east of the request's corner, packed
        north = (np.asarray(lat) * 1e7 - lat0) * LOCATION_SCALING_FACTOR
        return 1000.0 + np.round(north / spacing) * 100 + np.round(
            (np.asarray(lon) * 1e7 - lon0) * LOCATION_SCALING_FACTOR * np.cos(np.radians(46.8)) / spacing)

    mask = (1 << 0) | (1 << 9) | (1 << 55)
    msgs = blocks_for(ground, lat0, lon0, spacing, mask)
    assert [m.gridbit for m in msgs] == [0, 9, 55]
    for m in msgs:
        n0, e0 = (m.gridbit // 8) * 4, (m.gridbit % 8) * 4
        assert (m.lat, m.lon, m.grid_spacing) == (lat0, lon0, spacing)
        assert list(m.data) == [1000 + (n0 + x) * 100 + (e0 + y) for x in range(4) for y in range(4)]
    lat, _ = offset_e7(lat0, lon0, np.array([300.0]), np.array([0.0]))
    assert (lat[0] * 1e7 - lat0) * LOCATION_SCALING_FACTOR == pytest.approx(300.0)


def test_heights_are_rounded_up_and_uncovered_blocks_skipped() -> None:
    msgs = blocks_for(lambda la, lo: np.full(np.shape(la), 1500.2), 468_000_000, 98_000_000, 100, 0b11)
    assert all(v == 1501 for m in msgs for v in m.data)  # the vehicle's ground is never below the DEM's
    assert blocks_for(lambda la, lo: np.full(np.shape(la), np.nan), 468_000_000, 98_000_000, 100, 0b11) == []


def test_the_server_answers_a_vehicles_terrain_request_over_mavlink() -> None:
    gcs, vehicle = memory_pair()
    server = TerrainServer(lambda la, lo: np.full(np.shape(la), 812.0))
    stop = threading.Event()
    server.serve(gcs, stop)
    try:
        vehicle.send(mavlink2.MAVLink_terrain_request_message(468_000_000, 98_000_000, 100, (1 << 56) - 1))
        got = [m for m in iter(lambda: vehicle.recv(2.0), None) if m.get_type() == "TERRAIN_DATA"]
    finally:
        stop.set()
    assert sorted(m.gridbit for m in got) == list(range(56)) and server.blocks_sent == 56
    assert all(list(m.data) == [812] * 16 for m in got)


def test_blocks_off_the_dem_are_sent_at_the_outside_height() -> None:
    """Half a block off the model: its points there carry ``outside`` (never skipped, so AP's grid completes)."""
    def half(la: Any, lo: Any) -> Any:
        return np.where(np.asarray(lo) * 1e7 < 98_000_000 + 5, 1500.2, np.nan)

    msgs = blocks_for(half, 468_000_000, 98_000_000, 10, 0b1, outside=1530.0)
    assert len(msgs) == 1 and sorted(set(msgs[0].data)) == [1501, 1530]


def test_the_server_asks_the_vehicle_it_hears_for_its_terrain_requests() -> None:
    """ArduCopter sends TERRAIN_REQUEST only on a link that streams it: the server asks (SET_MESSAGE_INTERVAL
    for message 133) once it hears the vehicle, again each second until the vehicle acknowledges."""
    server = TerrainServer(lambda la, lo: np.full(np.shape(la), 812.0))
    sent: list[Any] = []
    beat = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)  # a quad running ArduPilot
    beat._header = mavlink2.MAVLink_header(0, srcSystem=46, srcComponent=1)
    gcs_beat = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    server.handle(gcs_beat, sent.append)
    assert sent == []  # another GCS is not the vehicle
    server.handle(beat, sent.append)
    server.handle(beat, sent.append)  # within the second: not asked twice
    assert [(m.command, m.target_system, m.param1, m.param2) for m in sent] == [(511, 46, 133, 500_000)]
    server._last_ask -= 2.0
    server.handle(mavlink2.MAVLink_command_ack_message(511, 0), sent.append)
    server.handle(beat, sent.append)
    assert server.stream_acked and len(sent) == 1 and server.stream_asks == 1


def test_a_vehicle_without_terrain_support_is_refused() -> None:
    gcs, vehicle = memory_pair()
    assert terrain_report(gcs, 46.8, 9.8, timeout=0.3) is None
    assert "no terrain support" in (vehicle_terrain_refusal(None) or "")
    none = mavlink2.MAVLink_terrain_report_message(468_000_000, 98_000_000, 0, 0.0, 0.0, 0, 0)
    assert "no terrain data" in (vehicle_terrain_refusal(none) or "")
    pending = mavlink2.MAVLink_terrain_report_message(468_000_000, 98_000_000, 0, 0.0, 0.0, 12, 0)
    assert "12 4x4 blocks still pending" in (vehicle_terrain_refusal(pending) or "")
    ready = mavlink2.MAVLink_terrain_report_message(468_000_000, 98_000_000, 10, 1501.0, 0.0, 0, 56)
    assert vehicle_terrain_refusal(ready) is None
    del vehicle
