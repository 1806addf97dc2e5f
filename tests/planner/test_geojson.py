"""GeoJSON footprints and no-fly zones: heights, holes, multipolygons, repairs, paths, lon/lat order."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from planner.geo import GeoFrame
from planner.geojson import GeoJsonSettings, _without_holes, obstacles_from_geojson
from planner.model import Mission
from planner.validation import validate_mission
from planner.world import World
from tests.conftest import SMALL_MISSION

FRAME = GeoFrame(47.397742, 8.545594, 488.0)


def lonlat(x: float, y: float) -> list[float]:
    g = FRAME.to_geodetic(np.array([x, y, 0.0]))
    return [float(g[1]), float(g[0])]


def ring(pts: list[tuple[float, float]]) -> list[list[float]]:
    r = [lonlat(x, y) for x, y in pts]
    return [*r, r[0]]


def square(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def feature(geometry: dict[str, Any], **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "geometry": geometry, "properties": props}


def poly(*rings: list[tuple[float, float]]) -> dict[str, Any]:
    return {"type": "Polygon", "coordinates": [ring(r) for r in rings]}


def collection(*features: dict[str, Any]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


def convert(fc: dict[str, Any], **kw: Any) -> tuple[list[dict[str, Any]], list[Any]]:
    return obstacles_from_geojson(fc, FRAME, GeoJsonSettings(**kw))


def test_heights_from_height_levels_and_min_height() -> None:
    fc = collection(
        feature(poly(square(0, 0, 10, 10)), height=12.5),
        feature(poly(square(20, 0, 30, 10)), **{"building:levels": 4}),
        feature(poly(square(40, 0, 50, 10)), **{"height": "21 m", "min_height": "6"}),
        feature(poly(square(60, 0, 70, 10)), **{"building:levels": "3", "building:min_level": 1}),
    )
    obs, issues = convert(fc, storey_height=3.5)
    assert issues == []
    assert [(o["z_min"], o["z_max"]) for o in obs] == [(0.0, 12.5), (0.0, 14.0), (6.0, 21.0), (3.5, 10.5)]
    assert all(o["kind"] == "prism" for o in obs)
    # lon / lat order: the first footprint is the 10 m square at the origin, east is x
    assert np.allclose(sorted(map(tuple, obs[0]["polygon"])), [(0, 0), (0, 10), (10, 0), (10, 10)], atol=1e-3)


def test_lon_lat_order_is_respected() -> None:
    """A footprint 0.001 degrees east of the origin lies at x ~ +75 m, y ~ 0 (not north)."""
    lon0, lat0 = FRAME.lon0, FRAME.lat0
    c = [[lon0 + 0.001, lat0], [lon0 + 0.0011, lat0], [lon0 + 0.0011, lat0 + 0.0001], [lon0 + 0.001, lat0]]
    obs, issues = convert(collection(feature({"type": "Polygon", "coordinates": [c]}, height=5)))
    assert issues == []
    xy = np.asarray(obs[0]["polygon"])
    assert 70 < xy[:, 0].min() < 80 and abs(xy[:, 1].min()) < 0.01


def test_a_footprint_without_height_is_refused_unless_a_default_is_set() -> None:
    fc = collection(feature(poly(square(0, 0, 10, 10)), building="yes"))
    obs, issues = convert(fc)
    assert obs == [] and [(i.path, i.kind) for i in issues] == [("geojson.features[0].properties.height", "missing")]
    obs, issues = convert(fc, default_height=9.0)
    assert obs[0]["z_max"] == 9.0 and [(i.kind, i.severity) for i in issues] == [("default_height", "warning")]


def test_a_courtyard_is_cut_out() -> None:
    outer, hole = square(0, 0, 60, 40), square(20, 10, 40, 30)
    obs, issues = convert(collection(feature(poly(outer, hole), height=20, id="way/1")))
    assert issues == []
    assert len(obs) >= 2 and all(o["id"].startswith("way/1#") for o in obs)
    union = shapely.union_all([Polygon(o["polygon"]) for o in obs])
    truth = Polygon(outer, [hole])
    assert union.symmetric_difference(truth).area < 1e-3
    m = copy.deepcopy(SMALL_MISSION)
    m["obstacles"] = [{k: v for k, v in o.items()} for o in obs]
    world = World.from_mission(Mission.model_validate(m))
    c = world.clearance(np.array([[30, 20, 5.0], [10, 20, 5.0], [30, 20, 25.0]]))
    assert c[0] == pytest.approx(10.0, abs=1e-6)  # the courtyard's middle is 10 m from its walls
    assert c[1] < 0  # inside the building
    assert c[2] == pytest.approx(np.hypot(10.0, 5.0), abs=1e-6)  # above the courtyard, 5 m over the roof


def test_multipolygon_and_invalid_ring_repaired_and_reported() -> None:
    multi = {"type": "MultiPolygon", "coordinates": [[ring(square(0, 0, 10, 10))], [ring(square(20, 0, 30, 10))]]}
    bow = poly([(50, 0), (60, 10), (60, 0), (50, 10)])
    obs, issues = convert(collection(feature(multi, height=10), feature(bow, height=8)))
    assert len([o for o in obs if str(o["id"]).startswith("geojson[0]")]) == 2
    repaired = [i for i in issues if i.kind == "repaired"]
    assert [(i.path, i.severity) for i in repaired] == [("geojson.features[1].geometry", "warning")]
    assert "Self-intersection" in repaired[0].message
    bow_parts = [Polygon(o["polygon"]) for o in obs if str(o["id"]).startswith("geojson[1]")]
    assert len(bow_parts) == 2 and sum(p.area for p in bow_parts) == pytest.approx(50.0, abs=1e-3)


def test_no_fly_zones_polygon_and_circle_with_floor_and_ceiling() -> None:
    fc = collection(
        feature(poly(square(0, 0, 100, 100)), kind="no_fly_zone", floor=30, ceiling=80),
        feature({"type": "Point", "coordinates": lonlat(300, 300)}, kind="no_fly_zone", radius=50),
        feature(poly(square(500, 0, 600, 100)), no_fly=True),
    )
    obs, issues = convert(fc, no_fly_ceiling=5000)
    assert issues == []
    assert (obs[0]["kind"], obs[0]["z_min"], obs[0]["z_max"]) == ("prism", 30.0, 80.0)
    assert obs[1]["kind"] == "cylinder" and obs[1]["radius"] == 50.0 and obs[1]["z_max"] == 5000.0
    assert np.allclose(obs[1]["center"], [300, 300], atol=1e-3)
    assert obs[2]["z_max"] == 5000.0


@pytest.mark.parametrize(
    ("feat", "path", "kind"),
    [
        (feature({"type": "LineString", "coordinates": [[8.5, 47.3], [8.6, 47.3]]}, height=3),
         "geojson.features[0].geometry.type", "unknown_kind"),
        (feature({"type": "Polygon", "coordinates": [[[8.5, 47.3], [8.5, 47.3]]]}, height=3),
         "geojson.features[0].geometry.coordinates[0]", "wrong_type"),
        (feature({"type": "Polygon", "coordinates": [[[47.3, 195.0], [47.4, 195.0], [47.4, 195.1]]]}, height=3),
         "geojson.features[0].geometry.coordinates", "out_of_range"),
        (feature(poly(square(0, 0, 10, 10)), height="tall"), "geojson.features[0].properties.height", "invalid_value"),
        (feature(poly(square(0, 0, 10, 10)), height=5, min_height=9), "geojson.features[0].properties",
         "invalid_value"),
        (feature({"type": "Point", "coordinates": [8.5, 47.3]}, kind="no_fly_zone"),
         "geojson.features[0].properties.radius", "missing"),
    ],
)
def test_bad_features_are_refused_at_their_path(feat: dict[str, Any], path: str, kind: str) -> None:
    _, issues = convert(collection(feat))
    assert (path, kind) in [(i.path, i.kind) for i in issues if i.severity == "error"]


def test_a_mission_carrying_geojson_validates_with_its_paths() -> None:
    m = copy.deepcopy(SMALL_MISSION)
    m["geojson"] = collection(
        feature(poly(square(450, 600, 550, 700)), height=40, id="way/7"),
        feature(poly([(200, 200), (260, 260), (260, 200), (200, 260)]), height=10),
    )
    report = validate_mission(m)
    assert report.ok, [str(p) for p in report.problems]
    assert report.mission is not None and report.mission.geojson is None
    ids = [o.id for o in report.mission.obstacles]
    assert "way/7" in ids and len(report.mission.obstacles) == 4 + 1 + 2
    assert [(p.path, p.kind) for p in report.problems] == [("geojson.features[1].geometry", "repaired")]
    # A task inside a footprint is refused like any obstacle.
    m["tasks"][0]["position"] = [500, 650, 20]
    bad = validate_mission(m)
    assert ("tasks[0].position", "inside_obstacle") in [(p.path, p.kind) for p in bad.errors]
    # And a broken feature is refused at its path, the rest still checked.
    m["geojson"]["features"][0]["properties"]["height"] = -3
    m["fleet"][0]["max_speed"] = 0
    worse = {(p.path, p.kind) for p in validate_mission(m).errors}
    assert {("geojson.features[0].properties.height", "invalid_value"), ("fleet[0].max_speed", "out_of_range")} <= worse


def test_too_many_features_are_refused() -> None:
    from planner.validation import Limits

    m = copy.deepcopy(SMALL_MISSION)
    m["geojson"] = collection(*[feature(poly(square(i * 20, 900, i * 20 + 10, 910)), height=5) for i in range(6)])
    report = validate_mission(m, Limits(max_features=5))
    assert [(p.path, p.kind) for p in report.errors] == [("geojson.features", "too_many")]


coords = st.floats(0, 100, allow_nan=False).map(lambda v: round(v, 3))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(coords, coords, st.floats(1, 8)), min_size=1, max_size=5))
def test_holes_split_into_simple_pieces_whose_union_is_the_footprint(holes: list[tuple[float, float, float]]) -> None:
    outer = Polygon(square(-20, -20, 120, 120))
    shape = outer
    for x, y, r in holes:
        shape = shape.difference(shapely.Point(x, y).buffer(r, quad_segs=3))
    for part in shapely.get_parts(shape):
        pieces = _without_holes(part)
        assert all(not p.interiors and p.is_valid and p.exterior.is_simple for p in pieces)
        assert shapely.union_all(pieces).symmetric_difference(part).area < 1e-6 * max(part.area, 1.0)
        assert sum(p.area for p in pieces) == pytest.approx(part.area, rel=1e-9)


def test_the_vectorised_simple_footprints_match_the_per_feature_path() -> None:
    """A generated district (courtyards, multipolygons, bow-ties, slivers): every obstacle and issue is what the
    per-feature path (``_prisms`` on each feature's own shapely polygons) gives, in the same order."""
    from planner import geojson
    from planner.scenarios import SCENARIO_ORIGIN, district_geojson

    fc = district_geojson(3, n_buildings=400)
    frame = GeoFrame(SCENARIO_ORIGIN.lat, SCENARIO_ORIGIN.lon, SCENARIO_ORIGIN.alt)
    fc["features"].append(feature(poly(square(0, 0, 0.001, 0.001)), height=5))  # a sliver: dropped, reported
    fast, fast_issues = obstacles_from_geojson(fc, frame)
    saved = geojson._simple_rings
    geojson._simple_rings = lambda footprints: {}  # type: ignore[assignment]
    try:
        slow, slow_issues = obstacles_from_geojson(fc, frame)
    finally:
        geojson._simple_rings = saved
    assert sum(1 for i in fast_issues if i.kind == "repaired") > 0 and len(fast) > 400
    assert fast == slow and [(i.path, i.kind, i.message) for i in fast_issues] == [
        (i.path, i.kind, i.message) for i in slow_issues]
    assert any(i.kind == "degenerate_polygon" for i in fast_issues)
