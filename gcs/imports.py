"""Missions from the files operators have: GeoJSON, QGroundControl ``.plan`` and KML.

Each reader turns a decoded file into a mission dict in the mission JSON contract (geographic forms
kept as given: ``planner.geo`` resolves them when the mission is read), merged over an optional
base mission that supplies what the file cannot (fleet, bounds, margin, planner settings):

- GeoJSON: footprints and no-fly zones go into the mission's ``geojson`` block as they are; Point
  features with ``"kind": "depot"`` / ``"task"`` become the depot / tasks (``alt``, ``alt_ref``,
  ``id``, ``service_time`` properties).
- QGC ``.plan``: ``plannedHomePosition`` is the depot (AMSL), each NAV_WAYPOINT a task whose hold
  (param1) is its service time, in the item's altitude frame (relative to home, AMSL or terrain);
  exclusion polygons / circles of the geofence become no-fly zones over the whole height (a 2D
  fence has none). A ``.plan`` written by ``gcs export --format qgc-plan`` also carries a
  ``"planner"`` block (tasks' ids and service times, obstacles with their heights), which QGC
  ignores and which makes the round trip exact.
- KML: Placemarks: Points named ``depot`` or anything else (tasks), Polygons (footprints; extruded
  ones take their height from the altitude, others need a ``height`` in ExtendedData).

Where nothing gives bounds, they are derived from the content (every node and footprint, 50 m
around, up to the highest task plus 50 m) and the result says so.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NotRequired, TypedDict

import numpy as np

from gcs.jsontypes import JsonObject

if TYPE_CHECKING:
    from fastkml.features import Placemark

    from planner.model import Mission

ALT_REF_OF_QGC_FRAME = {0: "amsl", 3: "relative", 5: "amsl", 6: "relative", 10: "agl", 11: "agl"}
NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_RTL, NAV_LOITER_TIME = 16, 22, 21, 20, 19
FENCE_CEILING = 10_000.0


class GeoPosition(TypedDict):
    """A position as the readers write it (WGS84; ``planner.geo`` resolves it with the mission)."""

    lat: float
    lon: float
    alt: float | None  # None: a GeoJSON point without one (the validator names it)
    alt_ref: NotRequired[str]


class DepotJson(TypedDict):
    position: GeoPosition


class TaskJson(TypedDict):
    id: str
    position: GeoPosition
    service_time: float


class ImportError_(ValueError):
    """A file that cannot become a mission; the message names the field."""


@dataclass
class Imported:
    """The mission dict and what the reader decided (shown to the user)."""

    mission: JsonObject
    notes: list[str] = field(default_factory=list)


def _merge(base: JsonObject | None, parts: JsonObject) -> JsonObject:
    out = copy.deepcopy(base) if base else {}
    for key, value in parts.items():
        if key == "tasks" and out.get("tasks"):
            out["tasks"] = [*out["tasks"], *value]
        elif key == "obstacles" and out.get("obstacles"):
            out["obstacles"] = [*out["obstacles"], *value]
        else:
            out[key] = value
    return out


# ----------------------------------------------------------------------------------------------
# GeoJSON


def from_geojson(doc: object, base: JsonObject | None = None) -> Imported:
    """A FeatureCollection -> mission (footprints / zones as the ``geojson`` block, nodes as positions)."""
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise ImportError_('not a GeoJSON FeatureCollection ({"type": "FeatureCollection", "features": [...]})')
    notes: list[str] = []
    keep: list[object] = []  # the other features, as read (validated with the mission)
    depot: DepotJson | None = None
    tasks: list[TaskJson] = []
    for k, f in enumerate(doc["features"]):
        props = (f.get("properties") or {}) if isinstance(f, dict) else {}
        geom = (f.get("geometry") or {}) if isinstance(f, dict) else {}
        kind = str(props.get("kind", "")).lower() if isinstance(props, dict) else ""
        if geom.get("type") == "Point" and kind in ("depot", "task"):
            c = geom.get("coordinates") or []
            if len(c) < 2:
                raise ImportError_(f"features[{k}].geometry.coordinates: a Point is [lon, lat(, alt)]")
            alt = props.get("alt", c[2] if len(c) > 2 else None)
            pos: GeoPosition = {"lat": c[1], "lon": c[0], "alt": alt}
            if "alt_ref" in props:
                pos["alt_ref"] = props["alt_ref"]
            if kind == "depot":
                depot = {"position": pos}
            else:
                tasks.append({"id": str(props.get("id", f"t{len(tasks) + 1:02d}")), "position": pos,
                              "service_time": props.get("service_time", 0.0)})
        else:
            keep.append(f)
    parts: JsonObject = {"geojson": {"type": "FeatureCollection", "features": keep}}
    if depot is not None:
        parts["depot"] = depot
    if tasks:
        parts["tasks"] = tasks
    notes.append(f"{len(keep)} footprint / zone feature(s), {len(tasks)} task(s)"
                 + (", the depot" if depot else ""))
    mission = _merge(base, parts)
    _derive_bounds(mission, notes)
    return Imported(mission, notes)


# ----------------------------------------------------------------------------------------------
# QGroundControl .plan


def from_qgc_plan(doc: object, base: JsonObject | None = None) -> Imported:
    """A QGC ``.plan`` -> mission: home -> depot, waypoints -> tasks, exclusion fences -> no-fly zones."""
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise ImportError_('not a QGroundControl plan (fileType "Plan")')
    mission_part = doc.get("mission")
    if not isinstance(mission_part, dict):
        raise ImportError_("mission: a .plan needs its mission object")
    home = mission_part.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) >= 3 and all(isinstance(v, int | float) for v in home[:3])):
        raise ImportError_("mission.plannedHomePosition: [lat, lon, alt AMSL] is needed for the depot")
    notes: list[str] = []
    meta = doc.get("planner") if isinstance(doc.get("planner"), dict) else None
    meta_tasks = {int(t["item"]): t for t in (meta or {}).get("tasks", [])}
    tasks: list[TaskJson] = []
    skipped: dict[int, int] = {}
    for j, item in enumerate(mission_part.get("items") or []):
        task = _qgc_task(item, f"mission.items[{j}]", j, meta_tasks if meta is not None else None, skipped,
                         len(tasks))
        if task is not None:
            tasks.append(task)
    if skipped:
        notes.append("not tasks: " + ", ".join(f"{n} x command {c}" for c, n in sorted(skipped.items())))
    _one_alt_ref(tasks, float(home[2]), notes)
    depot: DepotJson = {"position": {"lat": float(home[0]), "lon": float(home[1]), "alt": float(home[2]),
                                     "alt_ref": "amsl"}}
    parts: JsonObject = {"depot": depot, "tasks": tasks}
    if meta is not None:
        for key in ("origin", "safety_margin", "bounds", "name"):
            if key in meta:
                parts[key] = meta[key]
        parts["obstacles"] = list(meta.get("obstacles", []))
        notes.append(f"{len(tasks)} task(s) and {len(parts['obstacles'])} obstacle(s) with their heights from the "
                     "plan's planner block")
    else:
        parts["obstacles"] = _fence_zones(doc.get("geoFence"), notes)
        notes.append(f"{len(tasks)} waypoint(s) as tasks (hold = service time)")
    mission = _merge(base, parts)
    _derive_bounds(mission, notes)
    return Imported(mission, notes)


def _qgc_task(item: object, where: str, j: int, meta_tasks: dict[int, JsonObject] | None, skipped: dict[int, int],
              n_tasks: int) -> TaskJson | None:
    """One .plan item -> a task; None for another command (counted in ``skipped``) or, with the planner
    block's ``meta_tasks``, a pass-through waypoint of the exported trajectory."""
    if not isinstance(item, dict) or item.get("type") != "SimpleItem":
        what = item.get("type") if isinstance(item, dict) else "not an object"
        raise ImportError_(f"{where}: only SimpleItems can be read ({what}: a survey / complex item has no "
                           "single position)")
    cmd, frame, params = item.get("command"), item.get("frame"), item.get("params") or []
    if cmd not in (NAV_WAYPOINT, NAV_LOITER_TIME):
        code = int(cmd) if isinstance(cmd, int) else -1
        skipped[code] = skipped.get(code, 0) + 1
        return None
    jump = int(item.get("doJumpId", j + 1))
    if meta_tasks is not None and jump not in meta_tasks:
        return None  # a pass-through waypoint of the exported trajectory, not a task
    ref = ALT_REF_OF_QGC_FRAME.get(int(frame) if isinstance(frame, int) else -1)
    if ref is None:
        raise ImportError_(f"{where}.frame: frame {frame} is not a global frame (0, 3, 10 or their _INT twins)")
    if len(params) < 7 or params[4] is None or params[5] is None or params[6] is None:
        raise ImportError_(f"{where}.params: a waypoint needs latitude, longitude and altitude (params 5-7)")
    hold = float(params[0] or 0.0)
    t_meta = (meta_tasks or {}).get(jump, {})
    return {"id": str(t_meta.get("id", f"wp{n_tasks + 1:02d}")),
            "position": {"lat": float(params[4]), "lon": float(params[5]), "alt": float(params[6]), "alt_ref": ref},
            "service_time": float(t_meta.get("service_time", hold))}


def _one_alt_ref(tasks: list[TaskJson], home_alt: float, notes: list[str]) -> None:
    """A mission's tasks share one altitude reference: relative-to-home becomes AMSL by the home's altitude."""
    refs = {t["position"].get("alt_ref") for t in tasks}
    if len(refs) > 1 and "agl" not in refs:
        for t in tasks:
            alt = t["position"]["alt"]
            if t["position"].get("alt_ref") == "relative" and alt is not None:
                t["position"]["alt"] = home_alt + alt
                t["position"]["alt_ref"] = "amsl"
        notes.append(f"waypoints mix relative and AMSL frames: all written as AMSL (home at {home_alt:g} m AMSL)")


def _fence_zones(fence: object, notes: list[str]) -> list[JsonObject]:
    """Exclusion polygons and circles of a QGC geofence -> no-fly obstacles over the whole height."""
    if not isinstance(fence, dict):
        return []
    out: list[JsonObject] = []
    inclusion = 0
    for k, p in enumerate(fence.get("polygons") or []):
        if p.get("inclusion", True):
            inclusion += 1
            continue
        vertices = [{"lat": float(v[0]), "lon": float(v[1])} for v in p.get("polygon") or []]
        if len(vertices) < 3:
            raise ImportError_(f"geoFence.polygons[{k}].polygon: a polygon needs 3 vertices")
        out.append({"kind": "prism", "id": f"fence-polygon-{k}", "polygon": vertices, "z_min": 0.0,
                    "z_max": FENCE_CEILING})
    for k, c in enumerate(fence.get("circles") or []):
        if c.get("inclusion", True):
            inclusion += 1
            continue
        centre = c.get("circle", {}).get("center") or []
        radius = c.get("circle", {}).get("radius")
        if len(centre) < 2 or not isinstance(radius, int | float) or radius <= 0:
            raise ImportError_(f"geoFence.circles[{k}].circle: a circle needs a centre and a radius > 0")
        out.append({"kind": "cylinder", "id": f"fence-circle-{k}", "center": {"lat": float(centre[0]),
                    "lon": float(centre[1])}, "radius": float(radius), "z_min": 0.0, "z_max": FENCE_CEILING})
    if inclusion:
        notes.append(f"{inclusion} inclusion fence(s) not imported as obstacles (give bounds instead)")
    if out:
        notes.append(f"{len(out)} exclusion zone(s) as no-fly obstacles over the whole height (2D fences)")
    return out


def planner_block(mission: Mission, task_items: dict[str, int]) -> JsonObject:
    """What a QGC ``.plan`` cannot hold, for an exact re-import: task ids / service times, obstacles."""
    from gcs.mavlink.geodesy import LocalFrame

    frame = LocalFrame.of(mission.origin)

    def ll(x: float, y: float) -> dict[str, float]:
        g = frame.to_geodetic(np.array([x, y, 0.0]))
        return {"lat": round(float(g[0]), 10), "lon": round(float(g[1]), 10)}

    def ll3(p: Sequence[float]) -> JsonObject:
        g = frame.to_geodetic(np.asarray(p, dtype=np.float64))
        return {"lat": round(float(g[0]), 10), "lon": round(float(g[1]), 10), "alt": round(float(g[2]), 4),
                "alt_ref": "amsl"}

    obstacles: list[JsonObject] = []
    for o in mission.obstacles:
        d = o.model_dump(mode="json", exclude_none=True)
        if o.kind == "prism":
            d["polygon"] = [ll(x, y) for x, y in o.polygon]
        elif o.kind == "cylinder":
            d["center"] = ll(*o.center)
        elif o.kind == "box":
            d["min"], d["max"] = ll3(o.min), ll3(o.max)
        else:
            d["vertices"] = [ll3(v) for v in o.vertices]
        obstacles.append(d)
    by_id = {t.id: t for t in mission.tasks}
    return {
        "version": 1,
        "name": mission.name,
        "origin": mission.origin.model_dump(mode="json"),
        "bounds": mission.bounds.model_dump(mode="json"),
        "safety_margin": mission.safety_margin,
        "tasks": [{"id": tid, "item": item, "service_time": by_id[tid].service_time}
                  for tid, item in task_items.items() if tid in by_id],
        "obstacles": obstacles,
    }


# ----------------------------------------------------------------------------------------------
# KML


def from_kml(text: str, base: JsonObject | None = None, storey_height: float = 3.0) -> Imported:
    """KML Placemarks -> mission: Point ``depot`` / tasks, Polygons (extruded: height = altitude)."""
    from fastkml import kml
    from fastkml.utils import find_all

    try:
        # lxml refuses a str that declares its encoding: the text is already decoded.
        doc = kml.KML.from_string(re.sub(r"^\s*<\?xml[^>]*\?>", "", text))
    except Exception as exc:  # fastkml / lxml raise several types for broken XML
        raise ImportError_(f"not readable KML: {exc}") from None
    from fastkml.features import Placemark

    notes: list[str] = []
    features: list[JsonObject] = []
    depot: DepotJson | None = None
    tasks: list[TaskJson] = []
    placemarks = [pm for pm in find_all(doc, of_type=Placemark) if isinstance(pm, Placemark)]
    for k, pm in enumerate(placemarks):
        name = (pm.name or f"placemark-{k}").strip()
        data = _extended(pm)
        geom = pm.geometry
        if geom is None:
            continue
        gi: Any = geom.__geo_interface__  # Any: a GeoJSON geometry mapping, coordinates nested by its type
        if gi["type"] == "Point":
            pos = _kml_position(pm, gi["coordinates"], data)
            if name.lower() == "depot":
                depot = {"position": pos}
            else:
                tasks.append({"id": name, "position": pos, "service_time": float(data.get("service_time", 0.0))})
        elif gi["type"] in ("Polygon", "MultiPolygon"):
            features.append(_kml_footprint(pm, name, gi, data))
        else:
            notes.append(f"placemark {name!r}: {gi['type']} skipped (only Points and Polygons are read)")
    parts: JsonObject = {}
    if features:
        parts["geojson"] = {"type": "FeatureCollection", "features": features}
        parts["geojson_settings"] = {"storey_height": storey_height}
    if depot is not None:
        parts["depot"] = depot
    if tasks:
        parts["tasks"] = tasks
    notes.append(f"{len(features)} polygon(s), {len(tasks)} task(s)" + (", the depot" if depot else ""))
    mission = _merge(base, parts)
    _derive_bounds(mission, notes)
    return Imported(mission, notes)


def _kml_position(pm: Placemark, c: Sequence[float], data: dict[str, float | str]) -> GeoPosition:
    """A Point placemark's position; its altitude reference from ``alt_ref``, else the KML altitude mode
    (none or a ``...Ground`` mode: above ground; any other: AMSL)."""
    altitude_mode = str(getattr(getattr(pm, "kml_geometry", None), "altitude_mode", "") or "")
    alt = float(data.get("alt", c[2] if len(c) > 2 else 0.0))
    ref = str(data.get("alt_ref") or "") or ("amsl" if "absolute" in altitude_mode else
                                              "agl" if "ground" in altitude_mode or not altitude_mode else "amsl")
    return {"lat": float(c[1]), "lon": float(c[0]), "alt": alt, "alt_ref": ref}


def _kml_footprint(pm: Placemark, name: str, gi: JsonObject, data: dict[str, float | str]) -> JsonObject:
    """A Polygon placemark -> a GeoJSON footprint feature; an extruded one's altitude is its height."""
    props: JsonObject = {"id": name, **{k: v for k, v in data.items() if k != "id"}}
    coords = gi["coordinates"]
    first = coords[0][0] if gi["type"] == "Polygon" else coords[0][0][0]
    extruded = bool(getattr(getattr(pm, "kml_geometry", None), "extrude", False)) or len(first) > 2
    if "height" not in props and "building:levels" not in props and extruded and len(first) > 2:
        props["height"] = float(first[2])
    return {"type": "Feature", "properties": props,
            "geometry": {"type": gi["type"], "coordinates": _lonlat_only(coords)}}


def _lonlat_only(coords: Any) -> Any:  # Any: GeoJSON coordinate arrays nested to any depth (1-4)
    if coords and isinstance(coords[0], int | float):
        return [float(coords[0]), float(coords[1])]
    return [_lonlat_only(c) for c in coords]


def _extended(pm: Placemark) -> dict[str, float | str]:
    out: dict[str, float | str] = {}
    ext = getattr(pm, "extended_data", None)
    for el in getattr(ext, "elements", None) or []:
        name, value = getattr(el, "name", None), getattr(el, "value", None)
        if name is not None and value is not None:
            try:
                out[str(name)] = float(value)
            except ValueError:
                out[str(name)] = str(value)
    return out


# ----------------------------------------------------------------------------------------------


def _derive_bounds(mission: JsonObject, notes: list[str]) -> None:
    """Bounds from the content where none are given: every node and footprint, 50 m around."""
    if "bounds" in mission:
        return
    from planner.geo import resolve

    probe = copy.deepcopy(mission)
    probe["bounds"] = {"min": [-1e6, -1e6, -1e3], "max": [1e6, 1e6, 1e4]}
    resolved, issues = resolve(probe)
    if any(i.severity == "error" for i in issues):
        return  # the validator reports them
    pts: list[list[float]] = []
    depot = resolved.get("depot") or {}
    if isinstance(depot.get("position"), list):
        pts.append(depot["position"])
    pts += [t["position"] for t in resolved.get("tasks") or [] if isinstance(t.get("position"), list)]
    for o in resolved.get("obstacles") or []:
        if o.get("kind") == "prism":
            pts += [[x, y, 0.0] for x, y in o["polygon"]]
        elif o.get("kind") == "cylinder":
            (x, y), r = o["center"], o["radius"]
            pts += [[x - r, y - r, 0.0], [x + r, y + r, 0.0]]
    if not pts:
        return
    a = np.asarray(pts, dtype=np.float64)
    lo, hi = a.min(axis=0) - 50.0, a.max(axis=0) + 50.0
    top = max(float(a[:, 2].max()) + 50.0, 120.0)
    mission["bounds"] = {"min": [math.floor(lo[0]), math.floor(lo[1]), min(0.0, math.floor(a[:, 2].min()))],
                         "max": [math.ceil(hi[0]), math.ceil(hi[1]), math.ceil(top)]}
    notes.append(f"bounds derived from the content: {mission['bounds']}")
