"""Terrain from synthetic GeoTIFF DEMs (rasterio): coverage, AGL positions, the ground as an obstacle.

DEMs are written into tmp files: hills, a ridge between the depot and a task, a valley. The plan
over the ridge is certified independently against the DEM itself (rasterio's own sampling of the
raster at the trajectory's positions, bilinear between pixel centres): height above the ground >=
the safety margin everywhere outside the depot's take-off pad.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from gcs.cli import main
from gcs.terrain import _bilinear, parse_mission_file, pixel_of
from planner.context import PlanContext
from planner.geo import GeoFrame
from planner.parallel import ProcessPool
from planner.pipeline import plan_mission
from tests.conftest import SMALL_MISSION

LAT0, LON0, GROUND0 = 46.80, 9.80, 1500.0
PIXEL = 0.0002  # degrees: ~22 m north, ~15 m east


def write_dem(path: Path, surface: Any, extent: float = 0.03, nodata_box: bool = False) -> Path:
    """A WGS84 GeoTIFF of ``surface(east_m, north_m) -> metres AMSL`` around (LAT0, LON0)."""
    n = int(2 * extent / PIXEL)
    lon = LON0 - extent + PIXEL * (np.arange(n) + 0.5)
    lat = LAT0 + extent - PIXEL * (np.arange(n) + 0.5)
    frame = GeoFrame(LAT0, LON0, GROUND0)
    glon, glat = np.meshgrid(lon, lat)
    xy = frame.to_local(glat, glon, np.full_like(glat, GROUND0))
    z = surface(xy[..., 0], xy[..., 1]).astype(np.float32)
    if nodata_box:
        z[n // 2 - 12 : n // 2 - 6, n // 2 + 20 : n // 2 + 30] = -9999.0  # ~150-260 m north, 300-450 m east
    with rasterio.open(path, "w", driver="GTiff", height=n, width=n, count=1, dtype="float32", crs="EPSG:4326",
                       transform=from_origin(LON0 - extent, LAT0 + extent, PIXEL, PIXEL), nodata=-9999.0) as ds:
        ds.write(z, 1)
    return path


def ridge(x: Any, y: Any) -> Any:
    """Gentle ground rising east, and a 60 m ridge at x = 300 between the depot (0, 0) and the tasks."""
    return GROUND0 + 0.02 * x + 60.0 * np.exp(-(((x - 300.0) / 60.0) ** 2))


def hills_and_valley(x: Any, y: Any) -> Any:
    return (GROUND0 + 40.0 * np.exp(-((x - 250) ** 2 + (y - 250) ** 2) / 120.0**2)
            - 30.0 * np.exp(-((x + 250) ** 2 + (y - 100) ** 2) / 150.0**2))


def dem_mission(dem: Path, tasks: list[dict[str, Any]]) -> dict[str, Any]:
    m = copy.deepcopy(SMALL_MISSION)
    del m["origin"]
    m["name"] = "over-the-ridge"
    m["bounds"] = {"min": [-350, -300, -60], "max": [700, 350, 250]}
    m["safety_margin"] = 6.0
    m["depot"] = {"position": {"lat": LAT0, "lon": LON0, "alt": 0.0, "alt_ref": "agl"}}
    m["tasks"] = tasks
    m["obstacles"] = []
    m["terrain"] = {"kind": "dem", "path": dem.name, "step": 3.0}
    return m


def geo_task(tid: str, x: float, y: float, agl: float, service: float = 0.0) -> dict[str, Any]:
    g = GeoFrame(LAT0, LON0, GROUND0).to_geodetic(np.array([x, y, 0.0]))
    return {"id": tid, "service_time": service,
            "position": {"lat": float(g[0]), "lon": float(g[1]), "alt": agl, "alt_ref": "agl"}}


def test_dem_is_read_onto_the_local_frame(tmp_path: Path) -> None:
    dem = write_dem(tmp_path / "hills.tif", hills_and_valley)
    m = dem_mission(dem, [geo_task("peak", 250, 250, 20.0), geo_task("valley", -250, 100, 15.0)])
    text = json.dumps(m).encode()
    report = parse_mission_file(text, tmp_path / "mission.json")
    assert report.ok, [str(p) for p in report.errors]
    mission = report.mission
    assert mission is not None
    ground = float(hills_and_valley(0.0, 0.0))
    assert mission.origin.alt == pytest.approx(ground, abs=0.05)  # the depot's ground, from the DEM
    assert mission.depot.position == pytest.approx((0, 0, 0), abs=0.01)  # on the ground (the local grid's)
    # AGL tasks sit above the DEM's heights (a 40 m hill top, a 30 m deep valley), within what sampling
    # the surface at ~20 m pixels and resampling it loses at a summit.
    assert mission.tasks[0].position[2] == pytest.approx(hills_and_valley(250, 250) + 20.0 - ground, abs=1.0)
    assert mission.tasks[1].position[2] == pytest.approx(hills_and_valley(-250, 100) + 15.0 - ground, abs=1.0)
    assert any(o.id and o.id.startswith("terrain:") for o in mission.obstacles)
    # The ground is an obstacle: the staircase contains the surface, within one step of it.
    from planner.world import World

    world = World.from_mission(mission)
    rng = np.random.default_rng(1)
    xy = np.column_stack([rng.uniform(-150, 650, 300), rng.uniform(-250, 250, 300)])
    truth = hills_and_valley(xy[:, 0], xy[:, 1]) - ground
    far = np.hypot(xy[:, 0], xy[:, 1]) > 20  # outside the take-off pad
    on_ground = world.clearance(np.column_stack([xy, truth]))[far]
    assert np.all(on_ground <= 0.6)  # at (or inside) the staircase: never clear of the ground
    above = world.clearance(np.column_stack([xy, truth + 10.0]))[far]
    # Never farther from the staircase than from the ground; conservative (a step, the slope, a pixel's
    # rise) but not absurdly so.
    assert np.all(above <= 10.0 + 0.6)
    # The loss is bounded by a step (3 m) plus the DEM's rise over about a pixel's diagonal (27 m).
    fx, fy = xy[far, 0], xy[far, 1]
    slope = np.hypot(hills_and_valley(fx + 1, fy) - hills_and_valley(fx - 1, fy),
                     hills_and_valley(fx, fy + 1) - hills_and_valley(fx, fy - 1)) / 2.0
    assert np.all(above >= 10.0 - 3.0 - 1.5 * 27.0 * slope - 0.6)
    assert float(np.median(above)) > 10.0 - 3.0


def test_a_dem_that_does_not_cover_the_mission_is_refused(tmp_path: Path) -> None:
    dem = write_dem(tmp_path / "small.tif", hills_and_valley, extent=0.004)  # ~ +-300 m east, +-440 m north
    m = dem_mission(dem, [geo_task("t", 250, 0, 20.0)])
    report = parse_mission_file(json.dumps(m).encode(), tmp_path / "mission.json")
    assert [(p.path, p.kind) for p in report.errors] == [("terrain.path", "not_covering")]
    holes = write_dem(tmp_path / "holes.tif", hills_and_valley, nodata_box=True)
    report = parse_mission_file(json.dumps(dem_mission(holes, [geo_task("t", 250, 0, 20.0)])).encode(),
                                tmp_path / "mission.json")
    assert [(p.path, p.kind) for p in report.errors] == [("terrain.path", "not_covering")]
    missing = dem_mission(tmp_path / "nope.tif", [geo_task("t", 250, 0, 20.0)])
    report = parse_mission_file(json.dumps(missing).encode(), tmp_path / "mission.json")
    assert [(p.path, p.kind) for p in report.errors] == [("terrain.path", "invalid_value")]


def test_a_task_below_the_terrain_is_refused(tmp_path: Path) -> None:
    dem = write_dem(tmp_path / "ridge.tif", ridge)
    task = geo_task("inside-ridge", 300, 0, 0.0)
    task["position"] = {**task["position"], "alt": GROUND0 + 20.0, "alt_ref": "amsl"}  # the ridge top is +66 m
    m = dem_mission(dem, [task])
    report = parse_mission_file(json.dumps(m).encode(), tmp_path / "mission.json")
    assert ("tasks[0].position", "below_terrain") in [(p.path, p.kind) for p in report.errors]


def test_the_service_path_refuses_an_unread_dem() -> None:
    from planner.validation import validate_mission

    m = dem_mission(Path("dem.tif"), [geo_task("t", 250, 0, 20.0)])
    m["origin"] = {"lat": LAT0, "lon": LON0, "alt": GROUND0}
    report = validate_mission(m)
    assert [(p.path, p.kind) for p in report.errors] == [("terrain.grid", "missing")]


def test_the_grid_samples_are_bilinear_between_pixel_centres() -> None:
    band = np.ma.masked_array(np.array([[0.0, 10.0], [20.0, 30.0]]), mask=False)
    assert _bilinear(band, np.array([0.5]), np.array([0.5]))[0] == pytest.approx(15.0)
    assert math.isnan(_bilinear(band, np.array([3.0]), np.array([0.0]))[0])


def test_plan_over_a_ridge_keeps_the_margin_above_the_dem(tmp_path: Path) -> None:
    dem = write_dem(tmp_path / "ridge.tif", ridge)
    m = dem_mission(dem, [geo_task("beyond", 550, 40, 15.0, 5.0), geo_task("near", 120, -80, 10.0)])
    m["fleet"] = m["fleet"][:1]
    report = parse_mission_file(json.dumps(m).encode(), tmp_path / "mission.json")
    assert report.ok, [str(p) for p in report.errors]
    mission = report.mission
    assert mission is not None
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(1)))
    assert plan.unassigned == []
    traj = np.asarray(plan.uavs[0].trajectory.position)  # type: ignore[union-attr]
    frame = GeoFrame(mission.origin.lat, mission.origin.lon, mission.origin.alt)
    g = frame.to_geodetic(traj)
    with rasterio.open(dem) as ds:
        band = ds.read(1, masked=True).astype(np.float64)
        col, row = pixel_of(ds.transform, g[:, 1], g[:, 0])
    ground = _bilinear(band, row - 0.5, col - 0.5)
    height = g[:, 2] - ground
    pad = np.hypot(traj[:, 0], traj[:, 1]) <= mission.safety_margin + 2.0
    assert np.all(height[~pad] >= mission.safety_margin - 1e-6), float(height[~pad].min())
    assert float(traj[:, 2].max()) > 60.0  # it crossed the ridge (66 m above the depot's ground) ...
    assert np.all(height[~pad] < 200.0)  # ... without leaving for the sky


def test_validate_writes_the_resolved_mission(tmp_path: Path) -> None:
    dem = write_dem(tmp_path / "hills.tif", hills_and_valley)
    src = tmp_path / "mission.json"
    src.write_text(json.dumps(dem_mission(dem, [geo_task("peak", 250, 250, 20.0)])))
    out = tmp_path / "resolved.json"
    assert main(["validate", str(src), "--resolved", str(out)]) == 0
    resolved = json.loads(out.read_text())
    assert resolved["terrain"]["grid"]["spacing"] > 1 and "origin" in resolved
    from planner.model import Mission

    expected = float(hills_and_valley(250, 250) + 20.0 - hills_and_valley(0, 0))
    assert Mission.model_validate(resolved).tasks[0].position[2] == pytest.approx(expected, abs=1.0)


def test_the_upload_says_which_altitude_reference_it_wrote() -> None:
    from gcs.mavlink.geodesy import AltitudeFrame

    assert "GLOBAL_INT" in AltitudeFrame.AMSL.describe(1500.0)
    relative = AltitudeFrame.RELATIVE.describe(1498.95)
    assert "RELATIVE_ALT" in relative and "1498.95 m AMSL" in relative
