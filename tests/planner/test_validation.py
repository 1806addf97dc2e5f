"""The validator reports every problem with its exact JSON path and kind, and never crashes."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.validation import Limits, parse_mission_text, validate_mission
from tests.conftest import SMALL_MISSION

Mutation = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mutation:
    """A mutation that sets a dotted path (integers index lists)."""

    def apply(m: dict[str, Any]) -> None:
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        node: Any = m
        for p in parents:
            node = node[p]
        node[last] = value

    return apply


def _delete(key: str) -> Mutation:
    return lambda m: m.pop(key)


def _ceilings(metres: float) -> Mutation:
    def apply(m: dict[str, Any]) -> None:
        for uav in m["fleet"]:
            uav["ceiling"] = metres

    return apply


def _open_cube(m: dict[str, Any]) -> None:
    v = [[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [0, 0, 10], [10, 0, 10], [10, 10, 10], [0, 10, 10]]
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7]]
    m["obstacles"][3] = {"kind": "mesh", "vertices": v, "faces": f}  # the cube misses a face and a half


CATALOGUE: list[tuple[str, Mutation, str, str]] = [
    ("no tasks", _set("tasks", []), "tasks", "empty"),
    ("no UAVs", _set("fleet", []), "fleet", "empty"),
    ("NaN coordinate", _set("tasks.0.position", [100, math.nan, 50]), "tasks[0].position[1]", "not_finite"),
    ("infinite coordinate", _set("depot.position", [math.inf, 0, 0]), "depot.position[0]", "not_finite"),
    ("bounds missing", _delete("bounds"), "bounds", "missing"),
    ("depot missing", _delete("depot"), "depot", "missing"),
    ("bounds inverted", _set("bounds.max", [1000, -5, 300]), "bounds", "invalid_value"),
    ("task outside bounds", _set("tasks.1.position", [1200, 900, 60]), "tasks[1].position", "outside_bounds"),
    ("depot outside bounds", _set("depot.position", [500, 500, -3]), "depot.position", "outside_bounds"),
    ("task inside a box", _set("tasks.0.position", [350, 350, 50]), "tasks[0].position", "inside_obstacle"),
    ("task within the margin", _set("tasks.0.position", [350, 350, 103]), "tasks[0].position", "inside_obstacle"),
    ("depot inside a cylinder", _set("depot.position", [800, 420, 0]), "depot.position", "inside_obstacle"),
    ("task inside a prism", _set("tasks.2.position", [650, 130, 40]), "tasks[2].position", "inside_obstacle"),
    ("task inside a mesh", _set("tasks.2.position", [110, 610, 5]), "tasks[2].position", "inside_obstacle"),
    ("task beside a mesh face", _set("tasks.2.position", [100, 600, 63]), "tasks[2].position", "inside_obstacle"),
    ("task above every ceiling", _ceilings(40.0), "tasks[1].position", "above_ceiling"),
    ("duplicate task id", _set("tasks.2.id", "t1"), "tasks[2].id", "duplicate_id"),
    ("duplicate UAV id", _set("fleet.1.id", "u1"), "fleet[1].id", "duplicate_id"),
    ("duplicate obstacle id", _set("obstacles.1.id", "hall"), "obstacles[1].id", "duplicate_id"),
    (
        "bow-tie prism",
        _set("obstacles.1.polygon", [[600, 100], [700, 200], [700, 100], [600, 200]]),
        "obstacles[1].polygon",
        "self_intersecting",
    ),
    (
        "collinear prism",
        _set("obstacles.1.polygon", [[600, 100], [650, 100], [700, 100]]),
        "obstacles[1].polygon",
        "degenerate_polygon",
    ),
    ("two-point prism", _set("obstacles.1.polygon", [[600, 100], [700, 100]]), "obstacles[1].polygon", "too_short"),
    ("open mesh", _open_cube, "obstacles[3].faces", "mesh_not_closed"),
    ("mesh index out of range", _set("obstacles.3.faces.0", [0, 2, 9]), "obstacles[3].faces[0][2]", "bad_index"),
    ("unknown obstacle kind", _set("obstacles.0.kind", "sphere"), "obstacles[0]", "unknown_kind"),
    ("misspelt field", _set("tasks.0.servce_time", 3), "tasks[0].servce_time", "unknown_field"),
    ("negative service time", _set("tasks.0.service_time", -1), "tasks[0].service_time", "out_of_range"),
    ("negative speed", _set("fleet.0.max_speed", -2), "fleet[0].max_speed", "out_of_range"),
    ("unknown autopilot", _set("fleet.0.autopilot", "betaflight"), "fleet[0].autopilot", "invalid_choice"),
    ("negative beta", _set("objective.beta", -0.1), "objective.beta", "out_of_range"),
    ("negative margin", _set("safety_margin", -1), "safety_margin", "out_of_range"),
    ("planner typo", _set("planner.paths", {"populaton": 10}), "planner.paths.populaton", "unknown_field"),
    ("zero population", _set("planner.paths", {"population": 0}), "planner.paths.population", "out_of_range"),
    ("zero radius", _set("obstacles.2.radius", 0), "obstacles[2].radius", "out_of_range"),
    ("box inverted", _set("obstacles.0.max", [250, 400, 100]), "obstacles[0]", "invalid_value"),
    ("cylinder upside down", _set("obstacles.2.z_max", -10), "obstacles[2]", "invalid_value"),
    ("short position", _set("tasks.0.position", [100, 100]), "tasks[0].position[2]", "missing"),
    ("text coordinate", _set("tasks.0.position", ["east", 100, 50]), "tasks[0].position[0]", "wrong_type"),
    ("empty task id", _set("tasks.0.id", ""), "tasks[0].id", "too_short"),
    ("huge mesh index", _set("obstacles.3.faces.0", [0, 2, 2**70]), "obstacles[3].faces[0][2]", "out_of_range"),
    ("negative mesh index", _set("obstacles.3.faces.1", [-1, 1, 3]), "obstacles[3].faces[1][0]", "out_of_range"),
    ("astronomic coordinate", _set("tasks.0.position", [1e300, 0, 0]), "tasks[0].position[0]", "out_of_range"),
    ("unreachable task", _set("fleet", [SMALL_MISSION["fleet"][0] | {"endurance": 30}]), "tasks[1]", "unreachable"),
]


@pytest.mark.parametrize(("name", "mutate", "path", "kind"), CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_catalogue_reports_exact_path_and_kind(
    small_mission: dict[str, Any], name: str, mutate: Mutation, path: str, kind: str
) -> None:
    mutate(small_mission)
    report = validate_mission(small_mission)
    found = {(p.path, p.kind) for p in report.errors}
    assert (path, kind) in found, f"{name}: expected {path} {kind}, got {sorted(found)}"
    assert not report.ok and report.mission is None


def test_catalogue_has_30_distinct_problems() -> None:
    assert len({(c[2], c[3]) for c in CATALOGUE}) >= 30


def test_valid_mission_passes(small_mission: dict[str, Any]) -> None:
    report = validate_mission(small_mission)
    assert report.ok, [str(p) for p in report.problems]
    assert report.mission is not None and len(report.mission.tasks) == 3


def test_everything_is_reported_at_once(small_mission: dict[str, Any]) -> None:
    small_mission["fleet"][0]["max_speed"] = -1  # schema problem
    small_mission["tasks"][0]["position"] = [350, 350, 50]  # geometric problem
    small_mission["tasks"][2]["id"] = "t1"  # id problem
    small_mission["obstacles"][1]["polygon"] = [[600, 100], [700, 200], [700, 100], [600, 200]]
    found = {(p.path, p.kind) for p in validate_mission(small_mission).errors}
    assert {
        ("fleet[0].max_speed", "out_of_range"),
        ("tasks[0].position", "inside_obstacle"),
        ("tasks[2].id", "duplicate_id"),
        ("obstacles[1].polygon", "self_intersecting"),
    } <= found


def test_size_limits_are_configurable(small_mission: dict[str, Any]) -> None:
    report = validate_mission(small_mission, Limits(max_tasks=2))
    assert [(p.path, p.kind) for p in report.errors] == [("tasks", "too_many")]
    text = json.dumps(small_mission)
    big = parse_mission_text(text, Limits(max_request_bytes=len(text) - 1))
    assert [p.kind for p in big.errors] == ["too_large"]
    faces = validate_mission(small_mission, Limits(max_mesh_faces=3))
    assert [(p.path, p.kind) for p in faces.errors] == [("obstacles", "too_many")]


@pytest.mark.parametrize(
    ("text", "kind", "words"),
    [
        ('{"bounds": {"min": [0, 0', "not_json", "truncated"),
        ("this is not json", "not_json", "line 1 column 1"),
        ("[1, 2, 3]", "wrong_type", "not list"),
        ("null", "wrong_type", "not null"),
        (b"\xff\xfe{}", "not_json", "UTF-8"),
    ],
)
def test_malformed_text_gets_one_clear_problem(text: str | bytes, kind: str, words: str) -> None:
    report = parse_mission_text(text)
    assert len(report.problems) == 1
    assert report.problems[0].kind == kind
    assert words in report.problems[0].message


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
KEYS = ["bounds", "depot", "tasks", "obstacles", "fleet", "objective", "planner", "safety_margin", "origin"]


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from(KEYS), value=JSON, index=st.integers(0, 3), field=st.text(max_size=10))
def test_random_damage_never_crashes(key: str, value: Any, index: int, field: str) -> None:
    mission = copy.deepcopy(SMALL_MISSION)
    target = mission[key]
    if isinstance(target, list) and target and isinstance(target[index % len(target)], dict):
        target[index % len(target)][field or "id"] = value
    else:
        mission[key] = value
    report = validate_mission(mission)
    assert report.ok == (report.mission is not None)
    assert all(p.message for p in report.problems)


@settings(max_examples=100, deadline=None)
@given(data=JSON)
def test_random_documents_never_crash(data: Any) -> None:
    report = validate_mission(data)
    assert not report.ok
    assert report.problems
