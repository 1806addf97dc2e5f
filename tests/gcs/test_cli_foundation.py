"""The foundation's commands: schema, validate, scenario, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import main
from gcs.commands.scenario import mission_json
from planner.model import Mission
from planner.validation import parse_mission_text


def gcs(*args: str, stdin: bytes | None = None) -> subprocess.CompletedProcess[str]:
    """Run the real console entry point in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        input=stdin.decode() if stdin else None,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_schema_prints_the_mission_json_schema(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert {"bounds", "depot", "tasks", "fleet"} <= set(schema["required"])
    assert schema["$defs"]["UAV"]["properties"]["max_speed"]["description"].endswith("m/s.")


def test_validate_accepts_a_valid_mission(tmp_path: Path, small_mission: dict[str, Any]) -> None:
    f = tmp_path / "m.json"
    f.write_text(json.dumps(small_mission))
    r = gcs("validate", str(f))
    assert r.returncode == 0, r.stderr
    assert "valid (3 tasks, 2 UAVs, 4 obstacles)" in r.stdout


def test_validate_lists_every_problem_and_exits_2(tmp_path: Path, small_mission: dict[str, Any]) -> None:
    small_mission["tasks"][0]["position"] = [350, 350, 50]
    small_mission["fleet"][1]["max_speed"] = 0
    f = tmp_path / "m.json"
    f.write_text(json.dumps(small_mission))
    r = gcs("validate", str(f))
    assert r.returncode == 2
    assert "tasks[0].position" in r.stderr and "inside_obstacle" in r.stderr
    assert "fleet[1].max_speed" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("content", [b"{\"tasks\": [", b"\x00\x01garbage", b"[]", b""])
def test_malformed_file_is_one_clear_line(tmp_path: Path, content: bytes) -> None:
    f = tmp_path / "bad.json"
    f.write_bytes(content)
    r = gcs("validate", str(f))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 2  # the problem, then the summary line


def test_missing_file_is_one_clear_line(tmp_path: Path) -> None:
    r = gcs("validate", str(tmp_path / "nope.json"))
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: cannot read {tmp_path / 'nope.json'}: No such file or directory"


def test_scenario_is_byte_identical_and_validates(tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for f in (a, b):
        assert gcs("scenario", "--preset", "paper-240-24", "--seed", "1", "-o", str(f)).returncode == 0
    assert a.read_bytes() == b.read_bytes()
    report = parse_mission_text(a.read_bytes())
    assert report.ok, [str(p) for p in report.problems[:5]]
    assert report.mission is not None
    assert (len(report.mission.tasks), len(report.mission.fleet)) == (240, 24)


@pytest.mark.parametrize("preset", ["demo", "paper-60-6", "paper-120-12"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_preset_validates(preset: str, seed: int) -> None:
    report = parse_mission_text(mission_json(preset, seed))
    assert report.ok, [str(p) for p in report.problems[:5]]


def test_seeds_give_different_worlds() -> None:
    a = Mission.model_validate_json(mission_json("paper-60-6", 1))
    b = Mission.model_validate_json(mission_json("paper-60-6", 2))
    assert a.tasks[0].position != b.tasks[0].position


def test_scenario_fleet_is_heterogeneous() -> None:
    m = Mission.model_validate_json(mission_json("paper-120-12", 1))
    classes = {(u.max_speed, u.max_climb_rate, u.max_curvature) for u in m.fleet}
    assert 2 <= len(classes) <= 4
    kinds = {o.kind for o in m.obstacles}
    assert {"box", "prism", "cylinder"} <= kinds
