"""``gcs route``: methods, output file, and clear errors for bad instance files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.cli import main
from planner.fleet import evaluate_routes
from planner.model import FleetInstance, Routes
from tests.planner.fleet.instances import random_instance


@pytest.fixture
def instance_file(tmp_path: Path) -> Path:
    path = tmp_path / "instance.json"
    path.write_text(random_instance(2, 15, 3).model_dump_json())
    return path


@pytest.mark.parametrize("method", ["cost-greedy", "greedy-balance", "partition-only", "paper-full", "full", "default"])
def test_route_writes_routes_whose_objective_recomputes(instance_file: Path, tmp_path: Path, method: str) -> None:
    out = tmp_path / "routes.json"
    assert main(["route", str(instance_file), "--method", method, "--time-limit", "0.1", "-o", str(out)]) == 0
    routes = Routes.model_validate_json(out.read_text())
    instance = FleetInstance.model_validate_json(instance_file.read_text())
    assert routes.objective == evaluate_routes(instance, routes.routes)
    assert sorted(i for r in routes.routes for i in r[1:-1]) == list(range(1, 16))


def test_same_seed_same_routes(instance_file: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for out in (a, b):
        assert main(["route", str(instance_file), "--seed", "3", "--time-limit", "0.1", "-o", str(out)]) == 0
    assert json.loads(a.read_text())["routes"] == json.loads(b.read_text())["routes"]


def _run_bad(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]) -> str:
    path = tmp_path / "bad.json"
    path.write_text(text)
    assert main(["route", str(path), "-o", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_not_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "not JSON" in _run_bad(tmp_path, "{nope", capsys)


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["route", str(tmp_path / "absent.json")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_wrong_matrix_shape_names_the_field(
    instance_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = json.loads(instance_file.read_text())
    data["cost"][1] = data["cost"][1][:-1]
    assert "cost[1]" in _run_bad(tmp_path, json.dumps(data), capsys)


def test_wrong_budget_length_and_type_name_the_field(
    instance_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = json.loads(instance_file.read_text())
    data["budget"] = data["budget"][:1]
    assert "budget" in _run_bad(tmp_path, json.dumps(data), capsys)
    data = json.loads(instance_file.read_text())
    data["service_time"][2] = "long"
    assert "service_time[2]" in _run_bad(tmp_path, json.dumps(data), capsys)


def test_negative_cost_names_the_entry(instance_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = json.loads(instance_file.read_text())
    data["cost"][0][1][2] = -5
    assert "cost[0][1][2]" in _run_bad(tmp_path, json.dumps(data), capsys)


def test_unknown_method_is_refused(instance_file: Path) -> None:
    with pytest.raises(SystemExit):
        main(["route", str(instance_file), "--method", "magic"])
