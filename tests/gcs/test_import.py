"""gcs import: QGC .plan round trip, a hand-written .plan, GeoJSON and KML files, refusals."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.cli import main
from gcs.imports import ImportError_, from_kml, from_qgc_plan
from gcs.mavlink.export import export_plan
from gcs.mavlink.geodesy import LocalFrame
from planner.model import Mission, Plan
from planner.validation import validate_mission
from tests.conftest import SMALL_MISSION
from tests.sitl_mocks.conftest import mission, plan

__all__ = ["mission", "plan"]


def _base(m: Mission) -> dict[str, Any]:
    """What a .plan cannot carry: the fleet (and planner settings)."""
    return {"fleet": [u.model_dump(mode="json") for u in m.fleet], "planner": {"seed": 1}}


@pytest.mark.parametrize("uav", ["uav1", "uav2"])
def test_qgc_plan_round_trip_gives_the_same_tasks_and_obstacles(plan: Plan, mission: Mission, uav: str) -> None:
    doc = json.loads(export_plan(plan, mission, "qgc-plan", uav=uav))
    imported = from_qgc_plan(doc, _base(mission))
    report = validate_mission(imported.mission)
    assert report.ok, [str(p) for p in report.errors]
    back = report.mission
    assert back is not None
    flown = next(u for u in plan.uavs if u.uav == uav).tasks
    original = {t.id: t for t in mission.tasks}
    assert [t.id for t in back.tasks] == flown
    for t in back.tasks:
        o = original[t.id]
        assert t.service_time == o.service_time
        assert np.linalg.norm(np.subtract(t.position, o.position)) < 0.02  # degrees * 1e7 are ~1 cm
    assert back.depot.position == pytest.approx(mission.depot.position, abs=0.02)
    assert back.origin == mission.origin and back.safety_margin == mission.safety_margin
    assert len(back.obstacles) == len(mission.obstacles)
    for a, b in zip(back.obstacles, mission.obstacles, strict=True):
        assert (a.kind, a.id) == (b.kind, b.id)
        da, db = a.model_dump(), b.model_dump()
        for key in ("z_min", "z_max", "radius"):
            assert da.get(key) == db.get(key)
        for key in ("polygon", "center", "min", "max", "vertices"):
            if key in db:
                assert np.allclose(da[key], db[key], atol=1e-4), key


def _item(cmd: int, frame: int, lat: float, lon: float, alt: float, hold: float = 0.0, jump: int = 1) -> dict[str, Any]:
    return {"type": "SimpleItem", "autoContinue": True, "command": cmd, "doJumpId": jump, "frame": frame,
            "params": [hold, 0, 0, None, lat, lon, alt]}


def qgc_authored() -> dict[str, Any]:
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    g = [frame.to_geodetic(np.array(p, dtype=float)) for p in ([100, 100, 0], [300, 200, 0], [-150, 50, 0])]
    zone = [frame.to_geodetic(np.array([x, y, 0.0])) for x, y in ((150, -50), (250, -50), (200, 40))]
    circle = frame.to_geodetic(np.array([-100, -100, 0.0]))
    return {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 10, "hoverSpeed": 5,
                    "plannedHomePosition": [47.397742, 8.545594, 488.0],
                    "items": [_item(22, 3, 47.397742, 8.545594, 20, jump=1),
                              _item(16, 3, g[0][0], g[0][1], 40, hold=12, jump=2),
                              _item(178, 2, 0, 0, 0, jump=3),
                              _item(16, 0, g[1][0], g[1][1], 488 + 55, hold=0, jump=4),
                              _item(16, 3, g[2][0], g[2][1], 30, hold=3.5, jump=5),
                              _item(20, 2, 0, 0, 0, jump=6)]},
        "geoFence": {"version": 2,
                     "polygons": [{"version": 1, "inclusion": True, "polygon": [[47.39, 8.53], [47.40, 8.53],
                                                                                [47.40, 8.56], [47.39, 8.56]]},
                                  {"version": 1, "inclusion": False,
                                   "polygon": [[float(z[0]), float(z[1])] for z in zone]}],
                     "circles": [{"version": 1, "inclusion": False,
                                  "circle": {"center": [float(circle[0]), float(circle[1])], "radius": 25}}]},
        "rallyPoints": {"version": 2, "points": []},
    }


def test_a_qgc_authored_plan_becomes_a_mission() -> None:
    base = {"fleet": copy.deepcopy(SMALL_MISSION["fleet"])}
    imported = from_qgc_plan(qgc_authored(), base)
    report = validate_mission(imported.mission)
    assert report.ok, [str(p) for p in report.errors]
    m = report.mission
    assert m is not None
    assert [t.id for t in m.tasks] == ["wp01", "wp02", "wp03"]
    assert [t.service_time for t in m.tasks] == [12.0, 0.0, 3.5]
    assert m.tasks[0].position == pytest.approx((100, 100, 40), abs=0.01)  # relative to home
    assert m.tasks[1].position == pytest.approx((300, 200, 55), abs=0.01)  # AMSL
    assert (m.origin.lat, m.origin.lon, m.origin.alt) == (47.397742, 8.545594, 488.0)  # home is the origin
    kinds = [(o.kind, o.z_max) for o in m.obstacles]
    assert kinds == [("prism", 10_000.0), ("cylinder", 10_000.0)]
    assert np.allclose(m.obstacles[1].center, (-100, -100), atol=0.01)  # type: ignore[union-attr]
    assert any("inclusion" in n for n in imported.notes) and any("command 178" in n for n in imported.notes)


def test_a_plan_with_a_survey_item_is_refused_by_path() -> None:
    doc = qgc_authored()
    doc["mission"]["items"][1] = {"type": "ComplexItem", "complexItemType": "survey"}
    with pytest.raises(ImportError_, match=r"mission\.items\[1\].*ComplexItem"):
        from_qgc_plan(doc)
    with pytest.raises(ImportError_, match="plannedHomePosition"):
        from_qgc_plan({"fileType": "Plan", "mission": {"items": []}})


def test_cli_imports_geojson_with_a_base_mission(tmp_path: Path) -> None:
    frame = LocalFrame(47.397742, 8.545594, 488.0)

    def lonlat(x: float, y: float) -> list[float]:
        g = frame.to_geodetic(np.array([x, y, 0.0]))
        return [float(g[1]), float(g[0])]

    square = [lonlat(x, y) for x, y in ((200, 200), (260, 200), (260, 260), (200, 260), (200, 200))]
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [*lonlat(0, 0), 488.0]},
         "properties": {"kind": "depot", "alt_ref": "amsl"}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": lonlat(100, 300)},
         "properties": {"kind": "task", "id": "roof", "alt": 30, "alt_ref": "agl", "service_time": 5}},
        {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [square]},
         "properties": {"building": "yes", "building:levels": 6}},
    ]}
    src = tmp_path / "area.geojson"
    src.write_text(json.dumps(fc))
    base = tmp_path / "base.json"
    base.write_text(json.dumps({"fleet": SMALL_MISSION["fleet"], "safety_margin": 5.0}))
    out = tmp_path / "mission.json"
    assert main(["import", str(src), "--mission", str(base), "--storey-height", "3.5", "-o", str(out)]) == 0
    m = Mission.model_validate_json(out.read_text())
    assert m.tasks[0].id == "roof" and m.tasks[0].position == pytest.approx((100, 300, 30), abs=1e-6)
    assert m.obstacles[0].kind == "prism" and m.obstacles[0].z_max == 21.0  # type: ignore[union-attr]
    assert m.bounds.min[0] <= -50 and m.bounds.max[1] >= 350  # derived around the content
    # A broken file writes nothing and exits 2.
    fc["features"][2]["properties"] = {"building": "yes"}
    src.write_text(json.dumps(fc))
    out.unlink()
    assert main(["import", str(src), "--mission", str(base), "-o", str(out)]) == 2
    assert not out.exists()


KML = """<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2"><Document>
<Placemark><name>depot</name><Point><altitudeMode>absolute</altitudeMode>
  <coordinates>8.545594,47.397742,488</coordinates></Point></Placemark>
<Placemark><name>mast-top</name><Point><altitudeMode>relativeToGround</altitudeMode>
  <coordinates>8.5470,47.3985,45</coordinates></Point></Placemark>
<Placemark><name>hangar</name><Polygon><extrude>1</extrude><altitudeMode>relativeToGround</altitudeMode>
  <outerBoundaryIs><LinearRing><coordinates>
  8.5440,47.3970,18 8.5445,47.3970,18 8.5445,47.3973,18 8.5440,47.3973,18 8.5440,47.3970,18
  </coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>
</Document></kml>"""


def test_kml_points_and_an_extruded_polygon() -> None:
    imported = from_kml(KML, {"fleet": copy.deepcopy(SMALL_MISSION["fleet"])})
    report = validate_mission(imported.mission)
    assert report.ok, [str(p) for p in report.errors]
    m = report.mission
    assert m is not None
    assert [t.id for t in m.tasks] == ["mast-top"] and m.tasks[0].position[2] == pytest.approx(45.0)
    assert m.depot.position == pytest.approx((0, 0, 0), abs=1e-9)
    hangar = m.obstacles[0]
    assert hangar.kind == "prism" and hangar.id == "hangar" and hangar.z_max == 18.0  # type: ignore[union-attr]
    with pytest.raises(ImportError_, match="not readable KML"):
        from_kml("<kml><Placemark>")
