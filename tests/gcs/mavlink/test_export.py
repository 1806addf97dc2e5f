"""Exports: .plan structure, WPL 110 lines, GeoJSON features, CSV rows; the CLI around them."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.mavlink.export import export_plan
from gcs.mavlink.upload import UploadOptions, plans_for
from planner.model import Mission, Plan

ROOT = Path(__file__).resolve().parents[3]


def test_qgc_plan_structure(plan: Plan, mission: Mission) -> None:
    doc = json.loads(export_plan(plan, mission, "qgc-plan", uav="uav1"))
    assert (doc["fileType"], doc["version"], doc["mission"]["version"]) == ("Plan", 1, 2)
    items = doc["mission"]["items"]
    vp = plans_for(plan, mission, "uav1", None, UploadOptions())
    assert len(items) == len(vp.built.items)
    assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
    assert items[0]["command"] == 22 and items[0]["params"][3] is None  # NaN yaw -> null
    assert {i["frame"] for i in items} <= {2, 3}
    assert doc["geoFence"]["polygons"][0]["inclusion"] is True
    assert len(doc["rallyPoints"]["points"]) == 1


def test_qgc_plan_needs_a_uav_for_a_fleet(plan: Plan, mission: Mission) -> None:
    with pytest.raises(ValueError, match="one vehicle's mission"):
        export_plan(plan, mission, "qgc-plan")


def test_wpl_lines(plan: Plan, mission: Mission) -> None:
    text = export_plan(plan, mission, "wpl", uav="uav2")
    lines = text.strip().split("\n")
    assert lines[0] == "QGC WPL 110"
    rows = [line.split("\t") for line in lines[1:]]
    assert all(len(r) == 12 for r in rows)
    assert rows[0][:4] == ["0", "1", "0", "16"]  # home
    assert [r[0] for r in rows] == [str(k) for k in range(len(rows))]
    vp = plans_for(plan, mission, "uav2", None, UploadOptions())
    assert len(rows) == len(vp.built.items)  # ArduPilot: our home item is line 0


def test_geojson_and_csv(plan: Plan, mission: Mission) -> None:
    gj = json.loads(export_plan(plan, mission, "geojson"))
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds.count("trajectory") == 2 and kinds.count("route") == 2 and kinds.count("task") == 6
    assert kinds.count("obstacle") == kinds.count("inflated") == len(mission.obstacles)
    lon, lat, _ = gj["features"][0]["geometry"]["coordinates"]
    assert 8 < lon < 9 and 47 < lat < 48
    rows = list(csv.DictReader(io.StringIO(export_plan(plan, mission, "csv"))))
    assert len(rows) == sum(len(u.trajectory.t) for u in plan.uavs)  # type: ignore[union-attr]
    assert float(rows[0]["alt_amsl"]) == pytest.approx(mission.origin.alt)


def test_cli_export_and_bad_input(plan: Plan, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan_file = tmp_path / "plan.json"
    plan_file.write_text(plan.model_dump_json(by_alias=True))
    mission_file = ROOT / "configs/missions/example.json"
    out = tmp_path / "out.plan"
    assert main(["export", str(plan_file), "--mission", str(mission_file), "--format", "qgc-plan", "-o",
                 str(out)]) == 0
    assert (tmp_path / "out-uav1.plan").exists() and (tmp_path / "out-uav2.plan").exists()
    assert main(["export", str(plan_file), "--mission", str(mission_file), "--format", "csv", "-o",
                 str(tmp_path / "t.csv")]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text('{"mission": "x"}')
    assert main(["export", str(bad), "--mission", str(mission_file), "--format", "csv", "-o", str(out)]) == 2
    assert "objective" in capsys.readouterr().err
    assert main(["export", str(plan_file), "--mission", str(mission_file), "--format", "wpl", "-o", str(out),
                 "--chord-tolerance", "0"]) == 2


def test_cli_upload_to_the_mock_fleet(plan: Plan, tmp_path: Path, home: tuple[float, float, float],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    from sitl_mocks.faults import Faults
    from sitl_mocks.fleet import MockFleet

    plan_file = tmp_path / "plan.json"
    plan_file.write_text(plan.model_dump_json(by_alias=True))
    mission_file = str(ROOT / "configs/missions/example.json")
    with MockFleet(2, "px4", home=home, faults=[Faults(), Faults(item_limit=5)]) as fleet:
        args = ["upload", str(plan_file), "--mission", mission_file, "--connect-timeout", "3",
                "--vehicle", f"uav1={fleet.urls[0]},sysid=1,autopilot=px4"]
        assert main(args) == 0
        assert main([*args, "--vehicle", f"uav2={fleet.urls[1]},sysid=2,autopilot=px4"]) == 1
    out = capsys.readouterr().out
    assert "verified" in out and "too large" in out
    assert main(["upload", str(plan_file), "--mission", mission_file, "--vehicle", "uav1=ftp://x:1"]) == 2
    assert main(["upload", str(plan_file), "--mission", mission_file, "--vehicle", "ghost=udpin://127.0.0.1:1"]) == 2
