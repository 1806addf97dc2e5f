"""``gcs vehicles`` and ``gcs fly`` against mock vehicles: the state table, a refusal, a flight to the end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.mavlink.upload import UploadOptions, upload_fleet
from planner.model import Plan
from sitl_mocks.fleet import MockFleet
from tests.gcs.flights.plans import short_mission_and_plan
from tests.support.links import vehicle_links
from tests.support.plans import home_of


def test_gcs_fly_checks_starts_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Refused before the upload ('not_uploaded', exit 3); after it flown to the end with a report (exit 0)."""
    mission, plan = short_mission_and_plan()
    (tmp_path / "m.json").write_text(mission.model_dump_json(by_alias=True))
    (tmp_path / "p.json").write_text(plan.model_dump_json())
    with MockFleet(2, "px4", speedup=10.0, home=home_of(mission)) as fleet:
        args = ["fly", str(tmp_path / "p.json"), "--mission", str(tmp_path / "m.json"), "--time-scale", "10",
                *[f"--vehicle=uav{i + 1}={url},sysid={sid}" for i, (url, sid) in
                  enumerate(zip(fleet.urls, fleet.system_ids, strict=True))]]
        assert main(["vehicles", "--wait", "2", "--json",
                     *[f"--vehicle=v{i}={u},sysid={s}" for i, (u, s) in
                       enumerate(zip(fleet.urls, fleet.system_ids, strict=True))]]) == 0
        rows = json.loads(capsys.readouterr().out)
        assert [r["status"] for r in rows] == ["connected", "connected"]
        assert main(args) == 3
        assert "REFUSED not_uploaded" in capsys.readouterr().err
        links = vehicle_links(fleet, ["uav1", "uav2"])
        on_file = Plan.model_validate_json((tmp_path / "p.json").read_text())  # what gcs upload would send
        assert all(r.ok for r in upload_fleet(on_file, mission, links, UploadOptions()).values())
        assert main([*args, "--tracks", str(tmp_path / "t.geojson")]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["state"] == "done"
        assert all(v["tasks_reached"] == 1 for v in out["report"]["vehicles"].values())
        assert len(json.loads((tmp_path / "t.geojson").read_text())["features"]) == 2


def test_gcs_fly_trajectory_mode_needs_no_upload(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--mode trajectory: no mission on the vehicles, streamed on one clock, every task reached (exit 0)."""
    mission, plan = short_mission_and_plan()
    (tmp_path / "m.json").write_text(mission.model_dump_json(by_alias=True))
    (tmp_path / "p.json").write_text(plan.model_dump_json())
    with MockFleet(2, "px4", speedup=4.0, home=home_of(mission)) as fleet:
        code = main(["fly", str(tmp_path / "p.json"), "--mission", str(tmp_path / "m.json"), "--time-scale", "4",
                     "--mode", "trajectory", *[f"--vehicle=uav{i + 1}={url},sysid={sid}" for i, (url, sid) in
                                               enumerate(zip(fleet.urls, fleet.system_ids, strict=True))]])
        out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    assert out["state"] == "done" and all(v["phase"] == "landed" for v in out["vehicles"].values()), out
    assert all(v["tasks_reached"] == 1 for v in out["report"]["vehicles"].values())
