"""A city district as GeoJSON over a synthetic DEM (a ridge, a valley, a slope), planned end to end and certified
independently against the footprints and the terrain.

The district (thousands of footprints with courtyard holes, multipolygons, bow-tie rings, no-fly zones) comes
from ``planner.scenarios.district_mission``; the DEM is a WGS84 GeoTIFF written here. The mission is read as a
user's would be (``gcs.terrain.parse_mission_file``: the DEM read, the GeoJSON resolved over it) and planned.

The independent check knows nothing of the planner's prisms or staircase: it rebuilds every footprint from
the GeoJSON (pymap3d, shapely, holes kept), samples the raster itself (its own bilinear interpolation between
pixel centres) densely over each footprint near the route, and holds each building to the worst case of
every height convention: from the lowest ground under it (min_height) to the highest plus its height. The
exact distance from a point to such a vertical solid is the hypotenuse of the 2D distance and the vertical
gap; the height above the raster's ground must be >= the margin outside the take-off pad.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import rasterio
import shapely
import shapely.geometry
from numpy.typing import NDArray
from rasterio.transform import from_origin
from shapely.geometry import Point, Polygon

from gcs.terrain import parse_mission_file
from planner.context import PlanContext
from planner.model import Mission
from planner.parallel import ProcessPool
from planner.pipeline import plan_mission
from planner.scenarios import SCENARIO_ORIGIN, district_mission

Array = NDArray[np.float64]
LAT0, LON0, ALT0 = SCENARIO_ORIGIN.lat, SCENARIO_ORIGIN.lon, SCENARIO_ORIGIN.alt
PIXEL = 0.0002  # degrees: ~22 m north, ~15 m east


def surface(x: Any, y: Any) -> Any:
    """Ground (m AMSL): a slope up to the east, a 25 m ridge 170 m east of the depot, a 15 m deep valley south."""
    x, y = np.asarray(x), np.asarray(y)
    return (ALT0 + 0.02 * x + 25.0 * np.exp(-(((x - 170.0) / 45.0) ** 2))
            - 15.0 * np.exp(-(((y + 190.0) / 60.0) ** 2)) + 15.0 * math.exp(-((190.0 / 60.0) ** 2)))


def write_dem(path: Path, extent: float) -> Path:
    """The WGS84 GeoTIFF of ``surface`` over +- ``extent`` degrees around the district's origin."""
    n = int(2 * extent / PIXEL)
    lon = LON0 - extent + PIXEL * (np.arange(n) + 0.5)
    lat = LAT0 + extent - PIXEL * (np.arange(n) + 0.5)
    glon, glat = np.meshgrid(lon, lat)
    e, nn, _ = pymap3d.geodetic2enu(glat, glon, np.full_like(glat, ALT0), LAT0, LON0, ALT0)
    z = surface(e, nn).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=n, width=n, count=1, dtype="float32", crs="EPSG:4326",
                       transform=from_origin(LON0 - extent, LAT0 + extent, PIXEL, PIXEL), nodata=-9999.0) as ds:
        ds.write(z, 1)
    return path


def district_over_dem(tmp: Path, n_buildings: int, n_tasks: int, n_uavs: int, spread: float = 200.0,
                      seed: int = 3, crop: float | None = None,
                      fleet: list[dict[str, Any]] | None = None) -> tuple[dict[str, Any], Mission, Path]:
    """The district mission over the DEM (tasks AGL, the depot on the ground), as read by ``gcs``.

    ``crop``: a sub-district, the features with a vertex within ``crop`` metres (each axis) of the depot and
    bounds to match; ``fleet`` replaces the generated one.
    """
    data = district_mission(seed, n_buildings=n_buildings, n_tasks=n_tasks, n_uavs=n_uavs, spread=spread)
    half = float(data["bounds"]["max"][0])
    if crop is not None:
        def near(f: dict[str, Any]) -> bool:
            c = np.asarray(shapely.get_coordinates(shapely.geometry.shape(f["geometry"])))
            e, n, _ = pymap3d.geodetic2enu(c[:, 1], c[:, 0], np.full(len(c), ALT0), LAT0, LON0, ALT0)
            return bool(np.any((np.abs(e) <= crop) & (np.abs(n) <= crop)))

        data["geojson"] = {**data["geojson"], "features": [f for f in data["geojson"]["features"] if near(f)]}
        half = crop
    if fleet is not None:
        data["fleet"] = fleet
    dem = write_dem(tmp / "district-dem.tif", extent=(half + 150.0) / 75_000.0)
    data["origin"] = {"lat": LAT0, "lon": LON0, "alt": ALT0}
    data["depot"]["position"] = {"lat": LAT0, "lon": LON0, "alt": 0.0, "alt_ref": "agl"}
    for t in data["tasks"]:
        t["position"]["alt_ref"] = "agl"
    lo_z = float(surface(np.array([-half, half]), np.array([-half, half])).min() - ALT0) - 30.0
    data["bounds"] = {"min": [-half, -half, lo_z], "max": [half, half, 160.0]}
    data["terrain"] = {"kind": "dem", "path": dem.name, "step": 4.0}
    import json

    report = parse_mission_file(json.dumps(data).encode(), tmp / "mission.json")
    assert report.ok and report.mission is not None, [str(p) for p in report.errors]
    return data, report.mission, dem


class RasterGround:
    """The raster's own ground (m AMSL), bilinear between pixel centres, at local (x, y): the test's own code."""

    def __init__(self, dem: Path) -> None:
        with rasterio.open(dem) as ds:
            self.z = ds.read(1).astype(np.float64)
            self.inv = ~ds.transform

    def __call__(self, x: Array, y: Array) -> Array:
        lat, lon, _ = pymap3d.enu2geodetic(x, y, np.zeros_like(x), LAT0, LON0, ALT0)
        lon, lat, a = np.asarray(lon), np.asarray(lat), self.inv
        c, r = a.a * lon + a.b * lat + a.c - 0.5, a.d * lon + a.e * lat + a.f - 0.5
        c0, r0 = np.floor(c).astype(int), np.floor(r).astype(int)
        fc, fr = c - c0, r - r0
        z = self.z
        out: Array = (z[r0, c0] * (1 - fc) * (1 - fr) + z[r0, c0 + 1] * fc * (1 - fr) + z[r0 + 1, c0] * (1 - fc) * fr
                      + z[r0 + 1, c0 + 1] * fc * fr)
        return out


def _local(lon: float, lat: float) -> tuple[float, float]:
    e, n, _ = pymap3d.geodetic2enu(lat, lon, ALT0, LAT0, LON0, ALT0)
    return float(e), float(n)


def footprints(data: dict[str, Any]) -> list[tuple[Any, dict[str, Any]]]:
    """(shapely footprint with holes, properties) of every feature, straight from the GeoJSON."""
    out: list[tuple[Any, dict[str, Any]]] = []
    for f in data["geojson"]["features"]:
        g, p = f["geometry"], f["properties"]
        if g["type"] == "Point":
            out.append((Point(*_local(*g["coordinates"][:2])).buffer(p["radius"], quad_segs=64), p))
            continue
        polys = [g["coordinates"]] if g["type"] == "Polygon" else g["coordinates"]
        out.append((shapely.make_valid(shapely.union_all([
            Polygon([_local(*c) for c in rings[0]], [[_local(*c) for c in r] for r in rings[1:]])
            for rings in polys])), p))
    return out


def solid_of(shape: Any, props: dict[str, Any], ground: RasterGround) -> tuple[float, float]:
    """(bottom, top) in local z of a feature over the raster: the worst case of every height convention."""
    x0, y0, x1, y1 = shape.bounds
    gx, gy = np.meshgrid(np.arange(x0, x1 + 2.0, 2.0), np.arange(y0, y1 + 2.0, 2.0))
    keep = shapely.contains_xy(shape, gx, gy)
    boundary = np.asarray(shapely.get_coordinates(shape.boundary))
    xs = np.concatenate([gx[keep], boundary[:, 0]])
    ys = np.concatenate([gy[keep], boundary[:, 1]])
    g = ground(xs, ys) - ALT0
    if props.get("kind") == "no_fly_zone":
        return float(g.min()) + float(props.get("floor", 0.0)), float(g.max()) + float(props.get("ceiling", 1e4))
    levels = float(props["building:levels"]) if "building:levels" in props else None
    hi = float(str(props["height"]).split()[0]) if "height" in props else 3.0 * (levels or 0.0)
    return float(g.min()) + float(props.get("min_height", 0.0)), float(g.max()) + hi


def worst_clearance(points: Array, data: dict[str, Any], ground: RasterGround, reach: float) -> float:
    """The smallest exact distance from the points to the buildings and zones within ``reach`` of them."""
    feats = footprints(data)
    tree = shapely.STRtree([s for s, _ in feats])
    pi, fj = tree.query(shapely.points(points[:, :2]), predicate="dwithin", distance=reach)
    solids: dict[int, tuple[float, float]] = {}
    worst = math.inf
    for i, j in zip(pi.tolist(), fj.tolist(), strict=True):
        shape, props = feats[j]
        lo, hi = solids.setdefault(j, solid_of(shape, props, ground))
        x, y, z = points[i]
        d2 = shape.distance(Point(x, y))
        dz = max(lo - z, z - hi, 0.0)
        worst = min(worst, -1.0 if d2 == 0.0 and dz == 0.0 else math.hypot(d2, dz))
    return worst


def height_above_ground(points: Array, mission: Mission, ground: RasterGround) -> float:
    """The smallest height above the raster's ground of the points outside the depot's take-off pad."""
    depot = np.asarray(mission.depot.position)
    pad = mission.terrain.pad_radius if mission.terrain and mission.terrain.pad_radius else mission.safety_margin + 2
    away = np.hypot(points[:, 0] - depot[0], points[:, 1] - depot[1]) > pad
    h = points[away, 2] + ALT0 - ground(points[away, 0], points[away, 1])
    return float(h.min())


def densify(line: Array, step: float) -> Array:
    out = [line[:1]]
    for a, b in itertools.pairwise(line):
        k = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
        out.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.vstack(out)


def certify(data: dict[str, Any], mission: Mission, plan: Any, dem: Path) -> dict[str, float]:
    """The plan's worst clearance from the footprints and height above the DEM, by the independent check."""
    ground = RasterGround(dem)
    margin = mission.safety_margin
    samples = np.vstack([np.asarray(u.trajectory.position) for u in plan.uavs if u.trajectory is not None])
    raw = np.vstack([densify(np.asarray(leg.raw_path), 0.5) for u in plan.uavs for leg in u.legs])
    depot = np.asarray(mission.depot.position)
    away = np.linalg.norm(samples[:, :2] - depot[:2], axis=1) > 1e-6  # take-off / landing on the depot by design
    return {"footprints_trajectory": worst_clearance(samples[away], data, ground, margin),
            "footprints_raw": worst_clearance(raw, data, ground, margin),
            "terrain_trajectory": height_above_ground(samples, mission, ground),
            "terrain_raw": height_above_ground(raw, mission, ground)}


def test_a_district_over_a_dem_is_planned_and_certified_independently(tmp_path: Path) -> None:
    """2,000 footprints over a ridge and a valley: buildings stand on the DEM, the plan keeps the margin from
    every real building (worst-case height convention) and from the raster's ground."""
    data, mission, dem = district_over_dem(tmp_path, n_buildings=2000, n_tasks=5, n_uavs=2)
    ground = RasterGround(dem)
    # the footprints stand on the ground: a building on the ridge's flank reaches above its flat-ground height
    tops = [o.z_max for o in mission.obstacles if not str(o.id).startswith("terrain:") and o.kind == "prism"]
    assert len(tops) > 2000 and max(tops) > 60.0 + 10.0
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(2)))
    assert plan.unassigned == []
    got = certify(data, mission, plan, dem)
    margin = mission.safety_margin
    assert got["footprints_trajectory"] >= margin - 1e-6, got
    assert got["footprints_raw"] >= margin - 1e-6, got
    assert got["terrain_trajectory"] >= margin - 1e-6, got
    assert got["terrain_raw"] >= margin - 1e-6, got
    # the check can fail: the depot-to-task straight line at the depot's height crosses the ridge or a building
    far = max(mission.tasks, key=lambda t: abs(t.position[0]))
    line = np.linspace(np.asarray(mission.depot.position) + np.array([0, 0, 2.0]), np.asarray(far.position), 400)
    assert min(height_above_ground(line, mission, ground), worst_clearance(line, data, ground, margin)) < margin
