"""Mission validation that tells the user everything at once.

Types and ranges come from the pydantic model; beyond them this checks the geometry (depot and
tasks inside the bounds, outside every obstacle inflated by the safety margin, under some UAV's
ceiling), ids, polygons, meshes and sizes. Every problem carries the JSON path of the offending
field (``tasks[3].position``) and a sentence. The CLI (`gcs validate`) and the service use it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, Field, TypeAdapter, ValidationError
from shapely.validation import explain_validity

from planner.model import UAV, Bounds, Depot, MeshObstacle, Mission, Obstacle, PrismObstacle, Task

if TYPE_CHECKING:
    from planner.world.footprints import Footprints
    from planner.world.world import World

Severity = Literal["error", "warning"]


class Limits(BaseModel):
    """Size limits a deployment accepts; the service sets them from its settings."""

    max_tasks: int = Field(2000, ge=1)
    max_uavs: int = Field(200, ge=1)
    max_obstacles: int = Field(5000, ge=0)
    max_features: int = Field(20_000, ge=0, description="GeoJSON features of a mission (footprints, zones).")
    max_mesh_faces: int = Field(200_000, ge=0, description="Faces over all meshes of a mission.")
    max_request_bytes: int = Field(32 * 1024 * 1024, ge=1)


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a mission: where (JSON path), what kind, and a sentence for a person."""

    path: str
    kind: str
    message: str
    severity: Severity = "error"

    def __str__(self) -> str:
        return f"{self.path or '<mission>'}: {self.message} [{self.kind}]"


@dataclass
class ValidationReport:
    """The outcome: the parsed mission when there is no error, and every problem found."""

    mission: Mission | None
    problems: list[Problem] = field(default_factory=list)
    resolved: dict[str, Any] | None = None  # the decoded mission with files read in (a DEM), when any were
    world: World | None = None
    """The valid mission's ``World``, built to check its positions against the obstacles (None when it
    has none): ``plan_mission(report.mission, context=PlanContext(world=report.world))`` plans with it."""

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def ok(self) -> bool:
        return self.mission is not None and not self.errors


def format_path(loc: Sequence[int | str]) -> str:
    """('tasks', 3, 'position') -> 'tasks[3].position'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else part
    return out


def parse_mission_text(text: str | bytes, limits: Limits | None = None) -> ValidationReport:
    """Validate a mission given as JSON text; malformed input gets one clear problem."""
    limits = limits or Limits()
    size = len(text.encode() if isinstance(text, str) else text)
    if size > limits.max_request_bytes:
        return ValidationReport(
            None, [Problem("", "too_large", f"mission is {size} bytes; the limit is {limits.max_request_bytes}")]
        )
    try:
        data = json.loads(text.decode("utf-8") if isinstance(text, bytes) else text)
    except UnicodeDecodeError as exc:
        return ValidationReport(None, [Problem("", "not_json", f"mission is not UTF-8 text ({exc.reason})")])
    except json.JSONDecodeError as exc:
        hint = " (the file looks truncated)" if exc.pos >= len(exc.doc.rstrip()) else ""
        msg = f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}{hint}"
        return ValidationReport(None, [Problem("", "not_json", msg)])
    return validate_mission(data, limits)


def validate_mission(data: object, limits: Limits | None = None) -> ValidationReport:
    """Validate a decoded mission (a dict from JSON); never raises on bad input."""
    limits = limits or Limits()
    if not isinstance(data, dict):
        kind = type(data).__name__ if data is not None else "null"
        return ValidationReport(None, [Problem("", "wrong_type", f"a mission is a JSON object, not {kind}")])
    problems = list(_size_problems(data, limits))
    if problems:
        return ValidationReport(None, problems)
    data, geo_problems, placeholders = _resolve_geographic(data)
    problems.extend(geo_problems)
    mission: Mission | None = None
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        problems.extend(_schema_problems(exc))
    except (TypeError, ValueError, RecursionError) as exc:  # pragma: no cover - pydantic wraps these
        problems.append(Problem("", "invalid", f"mission could not be read: {exc}"))
    parts = _Parts.from_data(data) if mission is None else _Parts.from_mission(mission)
    worlds: list[World] = []
    problems.extend(_semantic_problems(parts, worlds))
    problems = _dedupe(problems, geo_problems, placeholders)
    if any(p.severity == "error" for p in problems) or mission is None:
        return ValidationReport(None, problems)
    return ValidationReport(mission, problems, world=worlds[0] if worlds else None)


def _resolve_geographic(data: dict[str, Any]) -> tuple[dict[str, Any], list[Problem], list[str]]:
    """Geographic positions and GeoJSON into local metres, with precise paths for what fails.

    A value that cannot be converted is replaced by a placeholder so the rest of the mission is still
    checked in the same pass; the paths of the placeholders come back so that no problem is reported
    about them (only the conversion's own problems are).
    """
    from planner.geo import has_geographic, is_geo, resolve

    if not has_geographic(data):
        return data, [], []
    resolved, issues = resolve(data)
    problems = [Problem(i.path, i.kind, i.message, i.severity) for i in issues]
    placeholders: list[str] = []
    if any(i.severity == "error" for i in issues):
        resolved = _placeholders(resolved, is_geo, placeholders)
    return resolved, problems, placeholders


def _placeholders(data: dict[str, Any], is_geo: Any, paths: list[str]) -> dict[str, Any]:
    """Unconverted geographic values -> [0, 0, 0] / [0, 0] so that the schema check can go on."""
    out = dict(data)
    if out.get("origin") is None:
        out["origin"] = {"lat": 0.0, "lon": 0.0, "alt": 0.0}
    if out.get("geojson") is not None:
        out["geojson"] = None
    depot = out.get("depot")
    if isinstance(depot, dict) and is_geo(depot.get("position")):
        out["depot"] = {**depot, "position": [0.0, 0.0, 0.0]}
        paths.append("depot")
    if isinstance(out.get("tasks"), list):
        tasks = []
        for i, t in enumerate(out["tasks"]):
            if isinstance(t, dict) and is_geo(t.get("position")):
                t = {**t, "position": [0.0, 0.0, 0.0]}
                paths.append(f"tasks[{i}]")
            tasks.append(t)
        out["tasks"] = tasks
    if isinstance(out.get("obstacles"), list):
        obstacles = []
        for k, o in enumerate(out["obstacles"]):
            if isinstance(o, dict):
                o = dict(o)
                before = dict(o)
                far = 9e6  # placeholders far from everything, so they block nothing
                for key in ("min", "max"):
                    if is_geo(o.get(key)):
                        o[key] = [far, far, 0.0] if key == "min" else [far + 1, far + 1, 1.0]
                if is_geo(o.get("center")):
                    o["center"] = [far, far]
                for key, width in (("polygon", 2), ("vertices", 3)):
                    if isinstance(o.get(key), list) and any(is_geo(v) for v in o[key]):
                        o[key] = [[far + j, far + j * j % 7] + [0.0] * (width - 2) for j in range(len(o[key]))]
                if o != before:
                    paths.append(f"obstacles[{k}]")
            obstacles.append(o)
        out["obstacles"] = obstacles
    return out


def _under(path: str, parent: str) -> bool:
    return path == parent or path.startswith(parent + ".") or path.startswith(parent + "[")


def _dedupe(problems: list[Problem], geo: list[Problem], placeholders: list[str]) -> list[Problem]:
    """One problem per (path, kind), and none about a placeholder (a value that failed conversion)."""
    out: list[Problem] = []
    seen: set[tuple[str, str]] = set()
    own = {id(p) for p in geo}
    for p in problems:
        key = (p.path, p.kind)
        if key in seen:
            continue
        if id(p) not in own and any(_under(p.path, f) or (p.path and _under(f, p.path)) for f in placeholders):
            continue
        seen.add(key)
        out.append(p)
    return out


# ----------------------------------------------------------------------------------------------


def _size_problems(data: dict[str, Any], limits: Limits) -> Iterable[Problem]:
    checks = (("tasks", limits.max_tasks), ("fleet", limits.max_uavs), ("obstacles", limits.max_obstacles))
    for key, cap in checks:
        value = data.get(key)
        if isinstance(value, list) and len(value) > cap:
            yield Problem(key, "too_many", f"{len(value)} entries; this service accepts at most {cap}")
    geojson = data.get("geojson")
    features = geojson.get("features") if isinstance(geojson, dict) else None
    if isinstance(features, list) and len(features) > limits.max_features:
        yield Problem("geojson.features", "too_many",
                      f"{len(features)} features; this service accepts at most {limits.max_features}")
    faces = 0
    for obstacle in data.get("obstacles") or [] if isinstance(data.get("obstacles"), list) else []:
        if isinstance(obstacle, dict) and isinstance(obstacle.get("faces"), list):
            faces += len(obstacle["faces"])
    if faces > limits.max_mesh_faces:
        yield Problem(
            "obstacles", "too_many", f"meshes have {faces} faces in all; the limit is {limits.max_mesh_faces}"
        )


_KIND_OF_ERROR = {
    "missing": "missing",
    "extra_forbidden": "unknown_field",
    "finite_number": "not_finite",
    "union_tag_invalid": "unknown_kind",
    "union_tag_not_found": "missing",
    "greater_than": "out_of_range",
    "greater_than_equal": "out_of_range",
    "less_than": "out_of_range",
    "less_than_equal": "out_of_range",
    "too_short": "too_short",
    "too_long": "too_long",
    "string_too_short": "too_short",
    "string_too_long": "too_long",
    "literal_error": "invalid_choice",
    "value_error": "invalid_value",
}


def _schema_problems(exc: ValidationError) -> Iterable[Problem]:
    for err in exc.errors(include_url=False):
        loc = [p for p in err["loc"] if not (isinstance(p, str) and p in {"box", "prism", "cylinder", "mesh"})]
        if err["type"] == "geographic":
            continue  # reported with its exact path by _resolve_geographic
        kind = _KIND_OF_ERROR.get(err["type"], "wrong_type")
        message = str(err["msg"])
        if loc == ["origin"] and kind == "missing":
            message = ("a mission must say where on Earth it is: give origin {lat, lon, alt} or the depot as "
                       "{lat, lon, alt, alt_ref} (local metres mean nothing without it)")
        if message.startswith("Value error, "):
            message = message[len("Value error, ") :]
        if kind == "not_finite":
            message = "must be a finite number (NaN and infinity are not allowed)"
        yield Problem(format_path(loc), kind, message)


@dataclass
class _Parts:
    """Whatever parts of a mission parse on their own, with their indices, for semantic checks."""

    bounds: Bounds | None
    margin: float
    depot: Depot | None
    tasks: list[tuple[int, Task]]
    obstacles: list[tuple[int, Obstacle]]
    fleet: list[tuple[int, UAV]]
    n_tasks_raw: int
    n_fleet_raw: int

    @classmethod
    def from_mission(cls, m: Mission) -> _Parts:
        return cls(
            m.bounds,
            m.safety_margin,
            m.depot,
            list(enumerate(m.tasks)),
            list(enumerate(m.obstacles)),
            list(enumerate(m.fleet)),
            len(m.tasks),
            len(m.fleet),
        )

    @classmethod
    def from_data(cls, data: dict[str, Any]) -> _Parts:
        margin = data.get("safety_margin", 5.0)
        ok_margin = isinstance(margin, int | float) and math.isfinite(margin) and margin >= 0
        tasks, obstacles, fleet = data.get("tasks"), data.get("obstacles"), data.get("fleet")
        return cls(
            _try(Bounds, data.get("bounds")),
            float(margin) if ok_margin else 0.0,
            _try(Depot, data.get("depot")),
            _each(Task, tasks),
            _each(_OBSTACLE, obstacles),
            _each(UAV, fleet),
            len(tasks) if isinstance(tasks, list) else -1,
            len(fleet) if isinstance(fleet, list) else -1,
        )


_OBSTACLE: TypeAdapter[Obstacle] = TypeAdapter(Obstacle)


def _try(model: Any, value: object) -> Any:
    try:
        if isinstance(model, TypeAdapter):
            return model.validate_python(value)
        return model.model_validate(value)
    except (ValidationError, TypeError, ValueError):
        return None


def _each(model: Any, values: object) -> list[tuple[int, Any]]:
    if not isinstance(values, list):
        return []
    parsed = ((i, _try(model, v)) for i, v in enumerate(values))
    return [(i, v) for i, v in parsed if v is not None]


def _semantic_problems(parts: _Parts, worlds: list[World]) -> Iterable[Problem]:
    """Everything the schema cannot see; the world built for the obstacle check goes into ``worlds``."""
    if parts.n_tasks_raw == 0:
        yield Problem("tasks", "empty", "a mission needs at least one task")
    if parts.n_fleet_raw == 0:
        yield Problem("fleet", "empty", "a mission needs at least one UAV")
    yield from _duplicates("tasks", parts.tasks)
    yield from _duplicates("fleet", parts.fleet)
    yield from _duplicates("obstacles", [(i, o) for i, o in parts.obstacles if o.id is not None])
    from planner.world.footprints import prism_footprints  # loads the world package: not at import time

    prints = prism_footprints([o for _, o in parts.obstacles])
    ok_rows: list[int] = []
    for row, (i, obstacle) in enumerate(parts.obstacles):
        found = list(_shape_problems(i, obstacle, prints, row))
        yield from found
        if not found:
            ok_rows.append(row)
    points: list[tuple[str, tuple[float, float, float]]] = []
    if parts.depot is not None:
        points.append(("depot.position", parts.depot.position))
    points += [(f"tasks[{i}].position", t.position) for i, t in parts.tasks]
    found_geometry: list[Problem] = []
    if parts.bounds is not None:
        found_geometry += _bounds_problems(parts.bounds, points, parts.fleet)
    if ok_rows and points:
        found_geometry += _obstacle_problems(parts, ok_rows, prints.take(ok_rows), points, worlds)
    yield from found_geometry
    depot_ok = parts.depot is not None and not any(p.path == "depot.position" for p in found_geometry)
    if depot_ok and parts.fleet:
        yield from _reach_problems(parts)


def _duplicates(section: str, items: Sequence[tuple[int, Any]]) -> Iterable[Problem]:
    first: dict[str, int] = {}
    for i, item in items:
        if item.id in first:
            yield Problem(
                f"{section}[{i}].id", "duplicate_id", f"id {item.id!r} is already used by {section}[{first[item.id]}]"
            )
        else:
            first[item.id] = i


def _shape_problems(i: int, o: Obstacle, prints: Footprints, row: int) -> Iterable[Problem]:
    """A prism's footprint (``prints[row]``, built with every other) that crosses itself or has no area."""
    path = f"obstacles[{i}]"
    if isinstance(o, PrismObstacle):
        if prints.crossing(row):
            why = explain_validity(prints.polygons[row])
            yield Problem(f"{path}.polygon", "self_intersecting", f"the footprint crosses itself ({why})")
        elif prints.degenerate(row):
            yield Problem(f"{path}.polygon", "degenerate_polygon", "the footprint has no area")
    elif isinstance(o, MeshObstacle):
        yield from _mesh_problems(path, o)


def _mesh_problems(path: str, o: MeshObstacle) -> Iterable[Problem]:
    import trimesh

    faces = np.asarray(o.faces, dtype=np.int64)
    n = len(o.vertices)
    bad = np.argwhere((faces < 0) | (faces >= n))
    if len(bad):
        f, c = (int(x) for x in bad[0])
        yield Problem(f"{path}.faces[{f}][{c}]", "bad_index", f"vertex index {faces[f, c]} is not in 0..{n - 1}")
        return
    degenerate = [k for k, (a, b, c) in enumerate(faces) if len({a, b, c}) < 3]
    if degenerate:
        yield Problem(f"{path}.faces[{degenerate[0]}]", "degenerate_face", "a face repeats a vertex")
        return
    mesh = trimesh.Trimesh(vertices=np.asarray(o.vertices, dtype=float), faces=faces, process=False)
    if not mesh.is_watertight:
        yield Problem(f"{path}.faces", "mesh_not_closed", "the mesh is not closed (watertight): it has open edges")
    elif not mesh.is_winding_consistent:
        yield Problem(f"{path}.faces", "mesh_not_closed", "the faces are not consistently oriented")
    elif abs(mesh.volume) < 1e-9:
        yield Problem(f"{path}.vertices", "degenerate_mesh", "the mesh encloses no volume")


def _bounds_problems(
    bounds: Bounds, points: list[tuple[str, tuple[float, float, float]]], fleet: list[tuple[int, UAV]]
) -> Iterable[Problem]:
    lo, hi = np.asarray(bounds.min), np.asarray(bounds.max)
    ceilings = [min(u.ceiling, hi[2]) if u.ceiling is not None else hi[2] for _, u in fleet]
    for path, p in points:
        q = np.asarray(p)
        if np.any(q < lo) or np.any(q > hi):
            yield Problem(
                path, "outside_bounds", f"position {list(p)} is outside the bounds {lo.tolist()}..{hi.tolist()}"
            )
        elif ceilings and p[2] > max(ceilings):
            yield Problem(
                path, "above_ceiling", f"altitude {p[2]} m is above every UAV's ceiling (highest {max(ceilings)} m)"
            )
    for i, u in fleet:
        if u.ceiling is not None and u.ceiling <= lo[2]:
            yield Problem(f"fleet[{i}].ceiling", "out_of_range", f"ceiling {u.ceiling} m is not above the ground")


def _obstacle_problems(
    parts: _Parts,
    rows: list[int],
    prints: Footprints,
    points: list[tuple[str, tuple[float, float, float]]],
    worlds: list[World],
) -> Iterable[Problem]:
    """Depot and tasks too close to the obstacles ``parts.obstacles[rows]`` (``prints``: their footprints)."""
    from planner.world.world import World  # heavy: loaded only when there are points to check

    far = 1e9
    bounds = parts.bounds or Bounds.model_construct(min=(-far, -far, -far), max=(far, far, far))
    obstacles = [parts.obstacles[r][1] for r in rows]
    world = World.from_geometry(bounds, parts.margin, obstacles, prints)
    if parts.bounds is not None and len(obstacles) == len(parts.obstacles):
        worlds.append(world)  # the mission's own world (every obstacle, its bounds and margin)
    xyz = np.asarray([p for _, p in points], dtype=float)
    clearance = world.clearance(xyz)
    for (path, p), c in zip(points, clearance, strict=True):
        if c < parts.margin:
            where = "inside an obstacle" if c < 0 else f"{c:.2f} m from an obstacle"
            yield Problem(
                path,
                "inside_obstacle",
                f"position {list(p)} is {where}; the safety margin is {parts.margin} m",
            )


def _reach_problems(parts: _Parts) -> Iterable[Problem]:
    """A task no UAV reaches even flying straight at full speed, inside its endurance, is impossible."""
    assert parts.depot is not None
    d = np.asarray(parts.depot.position)
    for i, t in parts.tasks:
        delta = np.asarray(t.position) - d
        horizontal = float(np.hypot(delta[0], delta[1]))
        best = math.inf
        for _, u in parts.fleet:
            up, down = max(delta[2], 0.0), max(-delta[2], 0.0)
            out = max(horizontal / u.max_speed, up / u.max_climb_rate, down / u.max_descent_rate)
            back = max(horizontal / u.max_speed, up / u.max_descent_rate, down / u.max_climb_rate)
            best = min(best, (out + back + t.service_time) / u.endurance)
        if best > 1.0:
            yield Problem(
                f"tasks[{i}]",
                "unreachable",
                "no UAV can fly out, serve this task and return within its endurance, even in a straight line",
            )
