"""Geographic input: the local frame's exact round trip, origin rules, altitude references, paths."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.geo import GeoFrame
from planner.model import Mission
from planner.validation import validate_mission
from tests.conftest import SMALL_MISSION

LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
FRAME = GeoFrame(LAT0, LON0, ALT0)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-89.5, 89.5),
    st.floats(-180.0, 180.0),
    st.floats(-400.0, 5000.0),
    st.floats(0.0, 20_000.0),
    st.floats(0.0, 2 * math.pi),
    st.floats(-500.0, 3000.0),
)
def test_round_trip_is_under_a_centimetre_within_20_km(
    lat0: float, lon0: float, alt0: float, r: float, bearing: float, z: float
) -> None:
    """Anywhere on Earth (poles and the antimeridian included), local -> WGS84 -> local < 1 cm."""
    frame = GeoFrame(lat0, lon0, alt0)
    p = np.array([r * math.sin(bearing), r * math.cos(bearing), z])
    g = frame.to_geodetic(p)
    assert -90 <= g[0] <= 90 and -180 <= g[1] <= 180
    back = frame.to_local(g[0], g[1], g[2])
    assert np.linalg.norm(back - p) < 0.01
    again = frame.to_geodetic(back)
    lon_m = abs((again[1] - g[1] + 180) % 360 - 180) * math.cos(math.radians(g[0]))  # degrees of longitude shrink
    assert abs(again[0] - g[0]) < 1e-9 and lon_m < 1e-9  # near the poles


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.15, 0.15), st.floats(-0.2, 0.2), st.floats(-300.0, 3000.0))
def test_geodetic_round_trip_near_the_origin(dlat: float, dlon: float, alt: float) -> None:
    lat, lon = LAT0 + dlat, LON0 + dlon
    p = FRAME.to_local(lat, lon, alt)
    g = FRAME.to_geodetic(p)
    assert abs(g[0] - lat) * 111_320 < 1e-3 and abs(g[1] - lon) * 75_000 < 1e-3 and abs(g[2] - alt) < 1e-9


def test_constant_z_is_a_constant_altitude_far_away() -> None:
    """The frame's z is altitude above the origin: at 20 km a point at z = 0 is still at alt0."""
    g = FRAME.to_geodetic(np.array([20_000.0, 0.0, 0.0]))
    assert g[2] == pytest.approx(ALT0)
    assert FRAME.to_local(g[0], g[1], ALT0)[2] == pytest.approx(0.0)


def test_north_east_agree_with_pymap3d_near_the_origin() -> None:
    import pymap3d

    lat, lon = LAT0 + 0.005, LON0 - 0.007
    e, n, _ = pymap3d.geodetic2enu(lat, lon, ALT0, LAT0, LON0, ALT0)
    assert np.allclose(FRAME.to_local(lat, lon, ALT0)[:2], [e, n], atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Missions


def _geo(dx: float, dy: float, alt: float, ref: str | None = "amsl") -> dict[str, Any]:
    g = FRAME.to_geodetic(np.array([dx, dy, 0.0]))
    out: dict[str, Any] = {"lat": float(g[0]), "lon": float(g[1]), "alt": alt}
    if ref is not None:
        out["alt_ref"] = ref
    return out


def geo_mission() -> dict[str, Any]:
    """SMALL_MISSION with its depot and tasks in WGS84 and no origin (so the depot is the origin)."""
    m = copy.deepcopy(SMALL_MISSION)
    del m["origin"]
    m["bounds"] = {"min": [-500, -500, 0], "max": [500, 500, 300]}
    m["depot"]["position"] = _geo(500, 500, 412.5, "amsl")
    for t in m["tasks"]:
        x, y, z = t["position"]
        t["position"] = _geo(x, y, z, "relative")
    for o in m["obstacles"]:
        if o["kind"] == "box":
            o["min"] = [v - 500 if i < 2 else v for i, v in enumerate(o["min"])]
            o["max"] = [v - 500 if i < 2 else v for i, v in enumerate(o["max"])]
        elif o["kind"] == "prism":
            o["polygon"] = [{"lat": float(g[0]), "lon": float(g[1])}
                            for g in (FRAME.to_geodetic(np.array([x, y, 0.0])) for x, y in o["polygon"])]
        elif o["kind"] == "cylinder":
            o["center"] = [o["center"][0] - 500, o["center"][1] - 500]
        else:
            o["vertices"] = [[x - 500, y - 500, z] for x, y, z in o["vertices"]]
    return m


def test_missing_origin_is_refused_at_origin() -> None:
    m = copy.deepcopy(SMALL_MISSION)
    del m["origin"]
    report = validate_mission(m)
    assert not report.ok
    assert [(p.path, p.kind) for p in report.errors] == [("origin", "missing")]
    assert "where on Earth" in report.errors[0].message


def test_an_origin_without_its_altitude_is_refused() -> None:
    m = copy.deepcopy(SMALL_MISSION)
    del m["origin"]["alt"]
    report = validate_mission(m)
    assert [(p.path, p.kind) for p in report.errors] == [("origin.alt", "missing")]


def test_a_geographic_depot_gives_the_origin() -> None:
    report = validate_mission(geo_mission())
    assert report.ok, [str(p) for p in report.problems]
    m = report.mission
    assert m is not None
    # The depot was at local (500, 500) of FRAME; it is the origin now, at its AMSL altitude.
    assert (m.origin.lat, m.origin.lon, m.origin.alt) == pytest.approx((*FRAME.to_geodetic(np.array([500, 500, 0]))[:2],
                                                                       412.5))
    assert m.depot.position == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert m.depot.geo is not None and m.depot.geo.alt_ref == "amsl"
    # Tasks were relative to the depot: same heights as the local form, 500 m shifted (the new
    # frame's north is turned by the meridian convergence, a few centimetres over 500 m).
    for t, local in zip(m.tasks, SMALL_MISSION["tasks"], strict=True):
        assert t.position == pytest.approx((local["position"][0] - 500, local["position"][1] - 500,
                                            local["position"][2]), abs=0.1)
        assert t.geo is not None and t.geo.alt_ref == "relative"
    prism = m.obstacles[1]
    assert prism.kind == "prism"
    assert np.allclose(prism.polygon, [[100, -400], [200, -400], [150, -300]], atol=0.1)
    assert [(p.path, p.kind) for p in report.problems] == [("origin", "derived")]


def test_the_resolved_mission_reads_back_unchanged() -> None:
    m = Mission.model_validate(geo_mission())
    again = Mission.model_validate(m.model_dump(mode="json", by_alias=True))
    assert again == m


def test_geographic_positions_with_a_given_origin() -> None:
    m = copy.deepcopy(SMALL_MISSION)
    m["tasks"][0]["position"] = _geo(100, 100, ALT0 + 50.0, "amsl")
    m["tasks"][1]["position"] = _geo(900, 900, 60.0, "amsl")
    m["tasks"][1]["position"]["alt"] = ALT0 + 60.0
    m["tasks"][2]["position"] = _geo(200, 800, ALT0 + 30.0, None)
    m["altitude_reference"] = "amsl"
    mission = Mission.model_validate(m)
    assert mission.tasks[0].position == pytest.approx((100, 100, 50), abs=1e-6)
    assert mission.tasks[1].position == pytest.approx((900, 900, 60), abs=1e-6)
    assert mission.tasks[2].position == pytest.approx((200, 800, 30), abs=1e-6)


def test_agl_on_flat_ground_is_height_above_z0() -> None:
    m = copy.deepcopy(SMALL_MISSION)
    m["tasks"][0]["position"] = _geo(100, 100, 50.0, "agl")
    m["tasks"][1]["position"] = _geo(900, 900, 60.0, "agl")
    mission = Mission.model_validate(m)
    assert mission.tasks[0].position[2] == pytest.approx(50.0)


GEO_CATALOGUE: list[tuple[str, str, Any, str, str]] = [
    ("latitude out of range", "tasks.0.position.lat", 91.0, "tasks[0].position.lat", "out_of_range"),
    ("longitude out of range", "tasks.1.position.lon", -181.5, "tasks[1].position.lon", "out_of_range"),
    ("latitude not a number", "tasks.0.position.lat", "47N", "tasks[0].position.lat", "wrong_type"),
    ("unknown altitude reference", "tasks.2.position.alt_ref", "msl", "tasks[2].position.alt_ref",
     "unknown_altitude_reference"),
    ("mixed altitude references", "tasks.2.position.alt_ref", "agl", "tasks[2].position.alt_ref",
     "mixed_altitude_reference"),
    ("no altitude reference", "tasks.1.position.alt_ref", None, "tasks[1].position.alt_ref", "missing"),
    ("depot relative to itself", "depot.position.alt_ref", "relative", "depot.position.alt_ref", "invalid_choice"),
    ("AGL depot without origin", "depot.position.alt_ref", "agl", "origin", "missing"),
    ("unknown field in a position", "tasks.0.position.height", 3.0, "tasks[0].position.height", "unknown_field"),
    ("vertex latitude out of range", "obstacles.1.polygon.0.lat", 120.0, "obstacles[1].polygon[0].lat",
     "out_of_range"),
]


@pytest.mark.parametrize(("what", "dotted", "value", "path", "kind"), GEO_CATALOGUE, ids=[c[0] for c in GEO_CATALOGUE])
def test_geographic_catalogue(what: str, dotted: str, value: Any, path: str, kind: str) -> None:
    m = geo_mission()
    *parents, last = [int(p) if p.isdigit() else p for p in dotted.split(".")]
    node: Any = m
    for p in parents:
        node = node[p]
    if value is None:
        node.pop(last)
    else:
        node[last] = value
    report = validate_mission(m)
    assert not report.ok
    found = [(p.path, p.kind) for p in report.errors]
    assert (path, kind) in found, found
    # The broken position does not drag spurious problems (placeholders) along.
    assert all(not k.startswith("inside_obstacle") for _, k in found)


def test_everything_is_reported_at_once_with_geographic_input() -> None:
    m = geo_mission()
    m["tasks"][0]["position"]["lat"] = 95.0
    m["fleet"][0]["max_speed"] = -1
    report = validate_mission(m)
    found = {(p.path, p.kind) for p in report.errors}
    assert {("tasks[0].position.lat", "out_of_range"), ("fleet[0].max_speed", "out_of_range")} <= found


def test_mission_model_refuses_broken_geographic_input_directly() -> None:
    from pydantic import ValidationError

    m = geo_mission()
    m["tasks"][0]["position"]["lat"] = 95.0
    with pytest.raises(ValidationError, match=r"tasks\[0\]\.position\.lat"):
        Mission.model_validate(m)


def test_resolving_leaves_the_input_untouched() -> None:
    from planner.geo import resolve

    m = geo_mission()
    m["geojson"] = {"type": "FeatureCollection", "features": []}
    before = copy.deepcopy(m)
    resolved, _ = resolve(m)
    assert m == before
    assert resolved["depot"]["position"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9) and "origin" not in m
