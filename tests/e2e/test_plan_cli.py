"""`gcs plan` end to end on the demo preset: a complete, certified, deterministic plan."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.commands.scenario import mission_json
from planner.model import Mission, Plan
from planner.world.certify import certify
from planner.world.world import World


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Mission, Plan, Path, Path]:
    tmp = tmp_path_factory.mktemp("plan")
    mission_file = tmp / "demo.json"
    mission_file.write_text(mission_json("demo", 1))
    out = tmp / "plan.json"
    db = tmp / "paths"
    r = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "plan", str(mission_file), "-o", str(out), "--path-db", str(db)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert "8/8 tasks" in r.stdout
    return Mission.model_validate_json(mission_file.read_text()), Plan.model_validate_json(out.read_text()), out, db


def test_every_task_is_served_exactly_once(planned: tuple[Mission, Plan, Path, Path]) -> None:
    mission, plan, _, _ = planned
    served = [t for u in plan.uavs for t in u.tasks]
    assert sorted(served) == sorted(t.id for t in mission.tasks)
    assert not plan.unassigned
    assert {u.uav for u in plan.uavs} == {u.id for u in mission.fleet}


def test_trajectories_are_depot_to_depot_and_certified(planned: tuple[Mission, Plan, Path, Path]) -> None:
    mission, plan, _, _ = planned
    world = World.from_mission(mission)
    depot = np.asarray(mission.depot.position)
    budgets = {u.id: u.endurance for u in mission.fleet}
    for u in plan.uavs:
        if not u.tasks:
            continue
        assert u.trajectory is not None
        pos = np.asarray(u.trajectory.position)
        assert np.linalg.norm(pos[0] - depot) < 1e-6 and np.linalg.norm(pos[-1] - depot) < 1e-6
        cert = certify(world, pos, mission.safety_margin)
        assert cert.ok, f"{u.uav}: {cert.reason}"
        assert u.realised_duration <= budgets[u.uav] + 1e-6
        assert np.all(np.diff(u.trajectory.t) > 0)


def test_second_run_reuses_the_path_database_and_gives_the_same_plan(
    planned: tuple[Mission, Plan, Path, Path],
) -> None:
    _, plan, out, db = planned
    again = out.with_name("again.json")
    mission_file = out.with_name("demo.json")
    r = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "plan", str(mission_file), "-o", str(again), "--path-db", str(db)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    second = Plan.model_validate_json(again.read_text())
    assert second.model_dump(exclude={"timings"}) == plan.model_dump(exclude={"timings"})
    assert second.timings["stage1.roadmap"] == 0.0, "a warm database needs no roadmap"


def test_invalid_mission_is_refused_with_exit_2(tmp_path: Path) -> None:
    data = json.loads(mission_json("demo", 1))
    data["tasks"][0]["position"] = [5000, 0, 0]
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    r = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "plan", str(f), "-o", str(tmp_path / "p.json")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "tasks[0].position" in r.stderr and "Traceback" not in r.stderr
