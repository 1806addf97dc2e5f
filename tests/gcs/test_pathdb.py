"""The on-disk path database and ``gcs matrices``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs.cli import main
from gcs.pathdb import SqlitePathStore, default_directory, open_path_store
from planner.context import PlanContext
from planner.model import FleetInstance, Mission, PathsFile, Plan
from planner.parallel import SerialExecutor
from planner.paths.matrix import build_pairwise_paths
from planner.paths.pathdb import StoredPath
from planner.pipeline import plan_mission
from planner.settings import PathSettings
from planner.world import World
from planner.world.certify import certify
from tests.support.counting import counting_smoother

EXAMPLE = Path(__file__).resolve().parents[2] / "configs" / "missions" / "example.json"


def test_round_trip_and_persistence(tmp_path: Path) -> None:
    line = np.array([[0.0, 0.0, 0.0], [1.5, 2.25, 3.125], [10, 20, 30]])
    store = SqlitePathStore(tmp_path)
    store.put_many({"a": StoredPath(line), "b": StoredPath(None, "enclosed")})
    store.close()
    again = open_path_store(tmp_path)
    got = again.get_many(["a", "b", "missing"])
    assert set(got) == {"a", "b"}
    assert got["a"].waypoints is not None and np.array_equal(got["a"].waypoints, line)
    assert got["b"].waypoints is None and got["b"].reason == "enclosed"
    assert len(again) == 2
    many = {f"k{i}": StoredPath(line + i) for i in range(2500)}  # more than one IN batch
    again.put_many(many)
    assert len(again.get_many(list(many))) == 2500


def test_default_location_is_under_the_user_data_dir() -> None:
    import platformdirs

    assert str(default_directory()).startswith(str(platformdirs.user_data_path()))


def test_a_second_build_over_the_same_world_plans_nothing(tmp_path: Path) -> None:
    mission = Mission.model_validate_json(EXAMPLE.read_text())
    def context() -> PlanContext:
        return PlanContext(store=SqlitePathStore(tmp_path), executor=SerialExecutor())

    first = build_pairwise_paths(mission, PathSettings(), context=context())
    second = build_pairwise_paths(mission, PathSettings(), context=context())
    assert second.instance.cost == first.instance.cost
    assert second.timings["refinement"] == 0.0 and second.timings["parallel_wall"] == 0.0
    # Different settings that shape paths are a different scope: nothing is reused.
    other = build_pairwise_paths(mission, PathSettings(extra_clearance=2.0), context=context())
    assert other.timings["parallel_wall"] > 0.0


def test_gcs_matrices_writes_instance_and_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, paths = tmp_path / "instance.json", tmp_path / "paths.json"
    code = main(
        [
            "matrices",
            str(EXAMPLE),
            "-o",
            str(out),
            "--paths",
            str(paths),
            "--path-db",
            str(tmp_path / "db"),
            "--no-progress",
            "--workers",
            "1",
        ]
    )
    assert code == 0
    inst = FleetInstance.model_validate_json(out.read_text())
    mission = Mission.model_validate_json(EXAMPLE.read_text())
    assert inst.n_tasks == len(mission.tasks) and inst.positions is not None and inst.nodes == mission.node_ids()
    pf = PathsFile.model_validate_json(paths.read_text())
    world = World.from_mission(mission)
    assert len(pf.paths) == (len(mission.tasks) + 1) * len(mission.tasks)
    assert all(certify(world, np.array(r.waypoints), mission.safety_margin).ok for r in pf.paths)
    assert "certified paths" in capsys.readouterr().out


def test_gcs_matrices_rejects_a_bad_mission_clearly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = json.loads(EXAMPLE.read_text())
    bad["tasks"][0]["position"] = [130.0, 140.0, 60.0]  # inside the box "hall"
    src = tmp_path / "bad.json"
    src.write_text(json.dumps(bad))
    code = main(
        ["matrices", str(src), "-o", str(tmp_path / "i.json"), "--path-db", str(tmp_path / "db"), "--no-progress"]
    )
    err = capsys.readouterr().err
    assert code == 2 and "tasks[0]" in err and "Traceback" not in err
    assert not (tmp_path / "i.json").exists()


def test_one_store_is_usable_from_several_threads(tmp_path: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    store = SqlitePathStore(tmp_path)
    line = np.zeros((2, 3))

    def work(i: int) -> int:
        store.put_many({f"t{i}": StoredPath(line + i)})
        return len(store.get_many([f"t{i}"]))

    with ThreadPoolExecutor(4) as pool:
        assert sum(pool.map(work, range(40))) == 40


def test_a_second_plan_on_the_path_db_smooths_no_leg_and_gives_the_same_plan(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    mission = Mission.model_validate_json(EXAMPLE.read_text())
    calls = counting_smoother(monkeypatch)

    def plan() -> Plan:  # a new store object each time: what is reused is on disk
        return plan_mission(mission, context=PlanContext(store=SqlitePathStore(tmp_path), executor=SerialExecutor()))

    first = plan()
    assert sum(calls) > 0
    smoothed = sum(calls)
    second = plan()
    assert sum(calls) == smoothed
    assert second.model_dump(exclude={"timings"}) == first.model_dump(exclude={"timings"})
