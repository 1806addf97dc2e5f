"""GeoJSON footprints and no-fly zones over a DEM: heights from the ground under each footprint, AGL / AMSL limits."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from planner.geojson import GeoJsonSettings, obstacles_from_geojson
from planner.world.terrain import Heightfield
from tests.planner.test_geojson import FRAME, collection, feature, lonlat, poly, square


def slope(x: Any, y: Any) -> Any:
    """A hillside: 0.2 m per metre east, a bump north."""
    return 0.2 * np.asarray(x) + 5.0 * np.sin(np.asarray(y) / 40.0)


def heightfield(spacing: float = 5.0) -> Heightfield:
    xs = -100.0 + spacing * np.arange(int(400 / spacing) + 1)
    ys = -100.0 + spacing * np.arange(int(400 / spacing) + 1)
    gx, gy = np.meshgrid(xs, ys)
    return Heightfield(-100.0, -100.0, spacing, slope(gx, gy).astype(np.float64))


def convert(fc: dict[str, Any], hf: Heightfield | None) -> tuple[list[dict[str, Any]], list[Any]]:
    return obstacles_from_geojson(fc, FRAME, GeoJsonSettings(), ground=hf)


def test_a_building_on_a_slope_contains_its_real_solid() -> None:
    """Top over the highest ground under the footprint, bottom over the lowest: every point of the real
    building (ground(x, y) + min_height .. ground(x, y) + height) is inside the prism's heights."""
    hf = heightfield()
    fp = [(10.0, 20.0), (60.0, 20.0), (60.0, 45.0), (35.0, 70.0), (10.0, 45.0)]
    obs, issues = convert(collection(feature(poly(fp), height=18, min_height=4)), hf)
    assert issues == []
    (o,) = obs
    inside = shapely.points(np.random.default_rng(1).uniform([10, 20], [60, 70], (4000, 2)))
    inside = np.array([[p.x, p.y] for p in inside if Polygon(fp).contains(p)])
    g = hf.ground(inside[:, 0], inside[:, 1])
    assert o["z_max"] >= float((g + 18).max()) - 1e-9  # the roof is inside everywhere
    assert o["z_min"] <= float((g + 4).min()) + 1e-9  # and so is the underside
    # not the flat-ground answer: the slope lifts the roof by the footprint's rise (10 m over 50 m east)
    assert o["z_max"] > 18 + 10.0
    flat, _ = convert(collection(feature(poly(fp), height=18, min_height=4)), None)
    assert (flat[0]["z_min"], flat[0]["z_max"]) == (4.0, 18.0)


def test_building_levels_are_above_the_ground_too() -> None:
    hf = heightfield()
    obs, _ = convert(collection(feature(poly(square(100, 0, 120, 20)), **{"building:levels": 4})), hf)
    lo, hi = hf.range_under(*Polygon(obs[0]["polygon"]).bounds) or (0.0, 0.0)
    assert hi > lo + 3.0  # the footprint's ground is not level
    assert lo - 2.0 <= obs[0]["z_min"] <= lo and hi + 12.0 <= obs[0]["z_max"] <= hi + 12.0 + 2.0  # a cell: 1.6 m


def test_no_fly_limits_agl_by_default_and_amsl_when_stated() -> None:
    """AGL floor over the lowest ground, AGL ceiling over the highest (the zone only grows); AMSL minus the
    origin's altitude; ED-269 limits in feet."""
    hf = heightfield()
    zone = poly(square(0, 0, 50, 50))
    fc = collection(
        feature(zone, kind="no_fly_zone", floor=30, ceiling=80),
        feature(zone, kind="no_fly_zone", floor=520, floor_ref="amsl", ceiling=600, ceiling_ref="AMSL"),
        feature({"type": "Point", "coordinates": lonlat(200, 200)}, kind="no_fly_zone", radius=30,
                lowerLimit=0, lowerVerticalReference="AGL", upperLimit=400, upperVerticalReference="AGL",
                uomDimensions="FT"),
    )
    obs, issues = convert(fc, hf)
    assert issues == []
    lo, hi = hf.range_under(*Polygon(obs[0]["polygon"]).bounds) or (0.0, 0.0)
    assert lo + 28 <= obs[0]["z_min"] <= lo + 30 and hi + 80 <= obs[0]["z_max"] <= hi + 82  # within a cell's rise
    assert (obs[1]["z_min"], obs[1]["z_max"]) == (pytest.approx(520 - FRAME.alt0), pytest.approx(600 - FRAME.alt0))
    cx, cy = obs[2]["center"]
    clo, chi = hf.range_under(cx - 30, cy - 30, cx + 30, cy + 30) or (0.0, 0.0)
    assert clo - 2 <= obs[2]["z_min"] <= clo and chi + 121.92 <= obs[2]["z_max"] <= chi + 123.92
    flat, _ = convert(fc, None)  # flat ground: AGL is above z = 0, the origin's altitude
    assert (flat[0]["z_min"], flat[0]["z_max"]) == (30.0, 80.0)
    assert flat[1]["z_min"] == pytest.approx(520 - FRAME.alt0)


@pytest.mark.parametrize(
    ("props", "path", "kind"),
    [
        ({"floor_ref": "wgs84"}, "geojson.features[0].properties.floor_ref", "unknown_altitude_reference"),
        ({"uomDimensions": "NM"}, "geojson.features[0].properties.uomDimensions", "invalid_choice"),
        ({"floor": 50, "ceiling": 20}, "geojson.features[0].properties", "invalid_value"),
    ],
)
def test_bad_zone_limits_are_refused_at_their_path(props: dict[str, Any], path: str, kind: str) -> None:
    _, issues = convert(collection(feature(poly(square(0, 0, 50, 50)), kind="no_fly_zone", **props)), heightfield())
    assert (path, kind) in [(i.path, i.kind) for i in issues if i.severity == "error"]


def test_a_footprint_outside_the_dem_is_refused() -> None:
    _, issues = convert(collection(feature(poly(square(900, 900, 920, 920)), height=10)), heightfield())
    assert [(i.path, i.kind) for i in issues] == [("geojson.features[0].geometry", "outside_terrain")]
