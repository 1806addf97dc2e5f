"""A mission over a synthetic DEM flown in mission mode on the real ArduCopter SITL (issue 15).

A WGS84 GeoTIFF (rasterio, written into tmp_path) with a 30 m ridge between the depot and the far
task; the mission gives its depot on the ground (``agl`` 0, so the origin is the depot's ground) and
its tasks ``agl``. It is read at the gcs edge (``gcs.terrain``), planned end to end (the ground is the
staircase obstacle of ``planner.world.terrain``), uploaded AMSL (``MAV_FRAME_GLOBAL_INT``) to an
ArduCopter whose home is the depot, flown in AUTO and judged from the vehicle's own GLOBAL_POSITION_INT:
its AMSL altitude minus the DEM (sampled from the raster itself, bilinear between pixel centres) is
never below the safety margin, every task is reached within 2 m.

The one exception, by design: inside the take-off / landing pad (``terrain.pad_radius``, default
margin + 2 m, around the depot) the terrain code cuts the ground out of the obstacle so the vehicle can
take off and land vertically; samples there are not held to the margin (docs/mission-format.md).
The judge is checked to fail on a flight that ignores the DEM (a straight line at the far task's
height through the ridge). Tried once on the SITL: the same plan uploaded relative to home with the
vehicle's home 20 m below the depot (home-altitude check off) flew 10.6 m inside the ridge and missed
the tasks by 17.6 m, and this test failed.
"""

from __future__ import annotations

import copy
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from numpy.typing import NDArray
from rasterio.transform import from_origin

from gcs.mavlink.builder import BuildOptions, build_mission
from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
from gcs.mavlink.upload import UploadOptions, upload_fleet
from gcs.terrain import _bilinear, parse_mission_file, pixel_of
from planner.context import PlanContext
from planner.geo import GeoFrame
from planner.model import Mission
from planner.parallel import ProcessPool
from planner.pipeline import plan_mission
from sitl_mocks.sitl import SitlVehicle
from tests.conftest import SMALL_MISSION
from tests.sitl.conftest import ARTIFACTS, SPEEDUP, FleetFactory
from tests.sitl.flying import Flown, judge_mission, link_of, samples_of, start_when_ready, wait_landed
from tests.support.plans import home_of

FIRST_INSTANCE = 40  # this branch's SITL instances and ports: 40-49, 15000-15099
BASE_PORT = 15000
LAT0, LON0, GROUND0 = 46.80, 9.80, 1500.0
PIXEL = 0.0001  # degrees: ~11 m north, ~7.6 m east
EXTENT = 0.004  # degrees either side of (LAT0, LON0): ~300 m east, ~440 m north


def ridge(x: Any, y: Any) -> Any:
    """Ground rising gently east, and a 30 m ridge at x = 100 m between the depot (0, 0) and the far task."""
    return GROUND0 + 0.02 * x + 30.0 * np.exp(-(((x - 100.0) / 25.0) ** 2))


def write_dem(path: Path) -> Path:
    """A WGS84 GeoTIFF of ``ridge(east_m, north_m)`` (metres AMSL) around (LAT0, LON0)."""
    n = int(2 * EXTENT / PIXEL)
    lon = LON0 - EXTENT + PIXEL * (np.arange(n) + 0.5)
    lat = LAT0 + EXTENT - PIXEL * (np.arange(n) + 0.5)
    glon, glat = np.meshgrid(lon, lat)
    xy = GeoFrame(LAT0, LON0, GROUND0).to_local(glat, glon, np.full_like(glat, GROUND0))
    z = ridge(xy[..., 0], xy[..., 1]).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=n, width=n, count=1, dtype="float32", crs="EPSG:4326",
                       transform=from_origin(LON0 - EXTENT, LAT0 + EXTENT, PIXEL, PIXEL), nodata=-9999.0) as ds:
        ds.write(z, 1)
    return path


def geo_task(tid: str, x: float, y: float, agl: float, service: float) -> dict[str, Any]:
    g = GeoFrame(LAT0, LON0, GROUND0).to_geodetic(np.array([x, y, 0.0]))
    return {"id": tid, "service_time": service,
            "position": {"lat": float(g[0]), "lon": float(g[1]), "alt": agl, "alt_ref": "agl"}}


def terrain_mission(dem: Path, upload_frame: str = "default") -> Mission:
    """One ArduCopter, two tasks 12 m above the ground: one before the ridge, one beyond it."""
    m = copy.deepcopy(SMALL_MISSION)
    del m["origin"]  # derived: the depot's ground, from the DEM
    m["name"] = "sitl-over-the-ridge"
    m["bounds"] = {"min": [-80, -120, -30], "max": [260, 120, 120]}
    m["safety_margin"] = 6.0
    m["depot"] = {"position": {"lat": LAT0, "lon": LON0, "alt": 0.0, "alt_ref": "agl"}}
    m["tasks"] = [geo_task("near", 40, -50, 12.0, 2.0), geo_task("beyond", 180, 30, 12.0, 3.0)]
    m["obstacles"] = []
    m["terrain"] = {"kind": "dem", "path": dem.name, "step": 3.0, "upload_frame": upload_frame}
    m["fleet"] = [{**m["fleet"][0], "id": "u1", "autopilot": "ardupilot", "max_speed": 8.0, "max_accel": 2.5,
                   "max_climb_rate": 3.0, "max_descent_rate": 2.0, "max_curvature": 0.12, "endurance": 1800.0}]
    report = parse_mission_file(json.dumps(m).encode(), dem.parent / "mission.json")
    assert report.ok and report.mission is not None, [str(p) for p in report.errors]
    mission: Mission = report.mission
    return mission


def dem_ground(dem: Path, lat: NDArray[np.float64], lon: NDArray[np.float64]) -> NDArray[np.float64]:
    """The raster's own ground (m AMSL) at (lat, lon), bilinear between pixel centres."""
    with rasterio.open(dem) as ds:
        band = ds.read(1, masked=True).astype(np.float64)
        col, row = pixel_of(ds.transform, lon, lat)
    out: NDArray[np.float64] = _bilinear(band, row - 0.5, col - 0.5)
    return out


def height_above_dem(dem: Path, mission: Mission, lla: NDArray[np.float64]) -> dict[str, Any]:
    """Height above the DEM of (lat, lon, alt AMSL) points: the minimum outside the pad, and where."""
    local = LocalFrame.of(mission.origin).to_local(lla)
    depot = np.asarray(mission.depot.position)
    pad = mission.terrain.pad_radius if mission.terrain is not None else None
    pad_radius = pad if pad is not None else mission.safety_margin + 2.0  # planner.geo's default
    outside = np.hypot(local[:, 0] - depot[0], local[:, 1] - depot[1]) > pad_radius
    height = lla[:, 2] - dem_ground(dem, lla[:, 0], lla[:, 1])
    assert np.all(np.isfinite(height)), "a point off the DEM"
    k = int(np.argmin(np.where(outside, height, np.inf)))
    return {"min_height_m": round(float(height[k]), 2), "at_local_m": [round(float(v), 1) for v in local[k]],
            "pad_radius_m": pad_radius, "samples_outside_pad": int(outside.sum())}


def vehicle_lla(vehicle: SitlVehicle) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The vehicle's own GLOBAL_POSITION_INT: (time_boot s, [lat, lon, alt AMSL], relative_alt m)."""
    t: list[float] = []
    lla: list[list[float]] = []
    rel: list[float] = []
    for r in vehicle.telemetry("GLOBAL_POSITION_INT"):
        if r.boot_ms is None or (t and r.boot_ms / 1000.0 <= t[-1]):
            continue
        f = r.fields
        t.append(r.boot_ms / 1000.0)
        lla.append([f["lat"] * 1e-7, f["lon"] * 1e-7, f["alt"] / 1000.0])
        rel.append(f["relative_alt"] / 1000.0)
    return np.array(t), np.array(lla), np.array(rel)


@pytest.mark.timeout(900)
def test_mission_over_a_dem_keeps_the_margin_above_the_ground(tmp_path: Path, sitl_fleet: FleetFactory) -> None:
    dem = write_dem(tmp_path / "ridge.tif")
    mission = terrain_mission(dem)
    frame = LocalFrame.of(mission.origin)
    margin = mission.safety_margin
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(1)))
    assert plan.unassigned == []
    up = plan.uavs[0]
    assert up.trajectory is not None

    # The judge can fail: a flight at the far task's height straight through the ridge is refused by it.
    beyond = np.asarray(next(t.position for t in mission.tasks if t.id == "beyond"))
    naive = np.linspace([0.0, 0.0, beyond[2]], beyond, 200)
    assert height_above_dem(dem, mission, frame.to_geodetic(naive))["min_height_m"] < margin
    planned = height_above_dem(dem, mission, frame.to_geodetic(np.asarray(up.trajectory.position)))
    assert planned["min_height_m"] >= margin - 1e-6, planned

    build = BuildOptions(speeds="model", altitude_frame=AltitudeFrame.AMSL)
    built = build_mission(up, mission, "ardupilot", build)
    home = home_of(mission)  # the depot, on the DEM's ground
    fleet = sitl_fleet("ardupilot", 1, home=home, first_instance=FIRST_INSTANCE, base_port=BASE_PORT)
    links = {up.uav: link_of(fleet, 0, "ardupilot", BASE_PORT)}
    options = UploadOptions(build=build, fence=False, rally=False, ceiling=False)
    res = upload_fleet(plan, mission, links, options)[up.uav]
    assert res.ok, (res.state, res.error)
    notes: dict[str, list[str]] = {}
    start_when_ready(plan, mission, links, SPEEDUP, notes=notes)
    vehicle = fleet.vehicles[0]
    wait_landed(vehicle, 1.6 * up.trajectory.t[-1] / SPEEDUP + 60)

    t, lla, rel = vehicle_lla(vehicle)
    flown = Flown.of(samples_of(vehicle), mission)
    i0, i1 = flown.flight()
    air = (t >= flown.t[i0]) & (t <= flown.t[i1])
    local = frame.to_local(lla[air])  # z from the vehicle's own AMSL altitude
    tasks = {tk.id: np.asarray(tk.position) for tk in mission.tasks}
    got: dict[str, Any] = {
        "autopilot_build": os.environ.get("ARDUPILOT_SITL"),
        "altitude_reference": build.altitude_frame.describe(home[2]),
        # the positional items' frames (2, MAV_FRAME_MISSION, has no position), as uploaded and read back
        "item_frames": sorted({int(it.frame) for it in built.items if it.seq > 0 and it.frame != 2}),
        "home_requested": [round(v, 7) for v in home],
        "home_reported": list(vehicle.home) if vehicle.home else None,
        "upload_notes": res.notes,
        "planned_min_height_m": planned["min_height_m"],
        "flown": height_above_dem(dem, mission, lla[air]),
        "task_miss_m": {tid: round(float(np.linalg.norm(local - tasks[tid], axis=1).min()), 2) for tid in up.tasks},
        "amsl_minus_home_plus_rel_max_m": round(float(np.abs(lla[air, 2] - home[2] - rel[air]).max()), 2),
        "max_altitude_above_depot_m": round(float(rel[air].max()), 1),
        "predicted_s": round(sum(leg.predicted for leg in res.legs), 2),
        **{k: v for k, v in judge_mission(mission, up, flown).items() if k in ("planned_s", "flown_s",
                                                                                "duration_ratio", "max_deviation_m")},
    }
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "flight_terrain_ardupilot.json").write_text(json.dumps(got, indent=2))
    print(json.dumps(got))
    assert got["item_frames"] == [AltitudeFrame.AMSL.mav_frame], got  # every positional item after home written AMSL
    assert got["flown"]["min_height_m"] >= margin, got
    assert max(got["task_miss_m"].values()) <= 2.0, got


TERRAIN_SPACING = 10  # metres: ArduPilot's terrain grid, fine enough for the 25 m wide ridge (default 100)


@pytest.mark.timeout(900)
def test_the_terrain_frame_is_flown_with_terrain_data_served_from_the_dem(tmp_path: Path,
                                                                          sitl_fleet: FleetFactory) -> None:
    """ArduCopter gets its terrain from the product's upload (``upload_fleet`` of a terrain-frame mission: the
    TerrainServer of the mission's DEM on the upload's own link, the TERRAIN_REQUEST stream asked for by the
    server itself, nothing written before TERRAIN_CHECK -> TERRAIN_REPORT shows data at every item), accepts and
    flies the items in MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: judged as above on its own GLOBAL_POSITION_INT. Its stock
    parameters but TERRAIN_SPACING: no stream-rate parameter is set. The upload's link closes when it is done; the
    flight's terrain is served as ``gcs fly`` would have to (not wired yet): by hand, on the third serial port,
    started only after the upload so the upload's own serving is what the vehicle's data came from."""
    import threading

    from gcs.mavlink.altitude import TERRAIN_FRAME, describe
    from gcs.mavlink.terrain_data import TerrainServer
    from gcs.mavlink.transport import open_transport
    from planner.world.terrain import Heightfield

    dem = write_dem(tmp_path / "ridge.tif")
    mission = terrain_mission(dem, upload_frame="terrain")
    frame = LocalFrame.of(mission.origin)
    margin = mission.safety_margin
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(1)))
    up = plan.uavs[0]
    assert up.trajectory is not None
    build = BuildOptions(speeds="model", altitude_frame=AltitudeFrame.AMSL)
    built = build_mission(up, mission, "ardupilot", build)
    assert {it.frame for it in built.items if it.seq > 0 and it.frame != 2} == {TERRAIN_FRAME}
    home = home_of(mission)
    base = BASE_PORT + 40
    fleet = sitl_fleet("ardupilot", 1, home=home, first_instance=FIRST_INSTANCE + 5, base_port=base,
                       params={"TERRAIN_ENABLE": 1, "TERRAIN_SPACING": TERRAIN_SPACING})
    links = {up.uav: link_of(fleet, 0, "ardupilot", base)}
    t_upload = time.monotonic()
    res = upload_fleet(plan, mission, links, UploadOptions(build=build, fence=False, rally=False, ceiling=False,
                                                           terrain_timeout=120.0))[up.uav]
    t_upload = time.monotonic() - t_upload
    got: dict[str, Any] = {
        "autopilot_build": os.environ.get("ARDUPILOT_SITL"), "terrain_spacing": TERRAIN_SPACING,
        "upload": {"state": res.state.value, "error": res.error, "seconds": round(t_upload, 1),
                   "terrain_notes": [n for n in res.notes if n.startswith("terrain:")]},
        "altitude_reference": describe(mission, build.altitude_frame, home[2]),
    }
    print(json.dumps(got))
    assert res.ok, (res.state, res.error, got)
    served = got["upload"]["terrain_notes"]
    assert served and " 0 TERRAIN_DATA blocks" not in served[0], got  # the upload itself served the DEM
    assert mission.terrain is not None and mission.terrain.grid is not None
    server = TerrainServer.of(frame, Heightfield.from_grid(mission.terrain.grid))
    terrain_link = open_transport(f"udpin://127.0.0.1:{base + 2}")  # ArduCopter's --serial2 sends here
    stop = threading.Event()
    server.serve(terrain_link, stop)
    try:
        start_when_ready(plan, mission, links, SPEEDUP)
        vehicle = fleet.vehicles[0]
        wait_landed(vehicle, 1.6 * up.trajectory.t[-1] / SPEEDUP + 60)
    finally:
        stop.set()
    t, lla, _ = vehicle_lla(vehicle)
    flown = Flown.of(samples_of(vehicle), mission)
    i0, i1 = flown.flight()
    air = (t >= flown.t[i0]) & (t <= flown.t[i1])
    local = frame.to_local(lla[air])
    tasks = {tk.id: np.asarray(tk.position) for tk in mission.tasks}
    got.update({"flown": height_above_dem(dem, mission, lla[air]),
                "task_miss_m": {tid: round(float(np.linalg.norm(local - tasks[tid], axis=1).min()), 2)
                                for tid in up.tasks},
                "flight_requests_served": server.requests, "flight_blocks_sent": server.blocks_sent})
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "flight_terrain_frame_ardupilot.json").write_text(json.dumps(got, indent=2))
    print(json.dumps(got))
    assert got["flown"]["min_height_m"] >= margin, got
    assert max(got["task_miss_m"].values()) <= 2.0, got
