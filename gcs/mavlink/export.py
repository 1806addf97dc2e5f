"""Plan exports: QGroundControl .plan, QGC WPL 110, GeoJSON and CSV trajectories.

The .plan and WPL files carry exactly the items an upload sends (same builder, same options), so a
file loaded into QGroundControl / Mission Planner flies what ``gcs upload`` would. Frames are written
the way QGC writes them (GLOBAL_RELATIVE_ALT 3 / GLOBAL 0 rather than their _INT twins, which MAVLink
treats as the same frame in MISSION_ITEM_INT); lat / lon in degrees with every digit of the 1e7 ints.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Literal

import numpy as np

from gcs.imports import planner_block
from gcs.jsontypes import JsonObject, JsonValue
from gcs.mavlink.builder import BuildOptions, build_mission
from gcs.mavlink.fence import FenceOptions, build_fence, footprint, obstacle_name
from gcs.mavlink.geodesy import LocalFrame, to_e7
from gcs.mavlink.items import Cmd, Frame, MissionItem
from planner.model import Mission, Plan

ExportFormat = Literal["qgc-plan", "wpl", "geojson", "csv"]
FORMATS: tuple[ExportFormat, ...] = ("qgc-plan", "wpl", "geojson", "csv")
PER_VEHICLE: frozenset[str] = frozenset({"qgc-plan", "wpl"})

_QGC_FRAME = {Frame.GLOBAL_RELATIVE_ALT_INT: Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_INT: Frame.GLOBAL,
              Frame.GLOBAL_TERRAIN_ALT_INT: Frame.GLOBAL_TERRAIN_ALT}
_FIRMWARE = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT


def _num(v: float) -> float | None:
    return None if math.isnan(v) else v


def _deg(e7: int) -> float:
    return e7 / 1e7


def _qgc_frame(frame: int) -> int:
    return int(_QGC_FRAME.get(frame, frame))  # type: ignore[call-overload]


def _choose_uav(plan: Plan, uav: str | None, fmt: str) -> str:
    ids = [u.uav for u in plan.uavs if u.trajectory is not None]
    if uav is not None:
        if uav not in ids:
            raise ValueError(f"uav {uav!r} has no trajectory in the plan (have: {', '.join(ids) or 'none'})")
        return uav
    if len(ids) == 1:
        return ids[0]
    raise ValueError(f"{fmt} holds one vehicle's mission: choose one UAV of {', '.join(ids)}")


def export_plan(plan: Plan, mission: Mission, fmt: ExportFormat, *, uav: str | None = None,
                options: BuildOptions | None = None, fence_options: FenceOptions | None = None) -> str:
    """The plan as text in ``fmt``; qgc-plan and wpl are per vehicle (``uav`` needed for a fleet)."""
    if fmt == "qgc-plan":
        return _qgc_plan(plan, mission, _choose_uav(plan, uav, fmt), options, fence_options)
    if fmt == "wpl":
        return _wpl(plan, mission, _choose_uav(plan, uav, fmt), options)
    if fmt == "geojson":
        return _geojson(plan, mission)
    if fmt == "csv":
        return _csv(plan, mission)
    raise ValueError(f"unknown export format {fmt!r} (one of {', '.join(FORMATS)})")


def _simple_item(item: MissionItem, jump_id: int) -> JsonObject:
    positional = item.frame != Frame.MISSION
    x = _deg(item.x) if positional else float(item.x)
    y = _deg(item.y) if positional else float(item.y)
    return {
        "type": "SimpleItem", "autoContinue": bool(item.autocontinue), "command": int(item.command),
        "doJumpId": jump_id, "frame": _qgc_frame(item.frame),
        "params": [_num(item.param1), _num(item.param2), _num(item.param3), _num(item.param4), x, y, item.z],
    }


def _qgc_plan(plan: Plan, mission: Mission, uav: str, options: BuildOptions | None,
              fence_options: FenceOptions | None) -> str:
    up = next(u for u in plan.uavs if u.uav == uav)
    built = build_mission(up, mission, None, options)
    items = built.items[1:] if built.autopilot == "ardupilot" else built.items  # home is plannedHomePosition
    fp = build_fence(plan, mission, built.autopilot, fence_options)
    polygons: list[JsonObject] = []
    circles: list[JsonObject] = []
    k = 0
    fence = fp.fence
    while k < len(fence):
        it = fence[k]
        if it.command in (Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION, Cmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            n = int(it.param1)
            polygons.append({"version": 1, "inclusion": it.command == Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                             "polygon": [[_deg(v.x), _deg(v.y)] for v in fence[k:k + n]]})
            k += n
        else:
            circles.append({"version": 1, "inclusion": it.command == Cmd.NAV_FENCE_CIRCLE_INCLUSION,
                            "circle": {"center": [_deg(it.x), _deg(it.y)], "radius": it.param1}})
            k += 1
    uav_model = next(u for u in mission.fleet if u.id == uav)
    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {
            "version": 2, "firmwareType": _FIRMWARE[built.autopilot], "vehicleType": 2,
            "cruiseSpeed": uav_model.max_speed, "hoverSpeed": uav_model.max_speed,
            "globalPlanAltitudeMode": 1 if (options or BuildOptions()).altitude_frame.value == "relative" else 2,
            "plannedHomePosition": [built.home[0], built.home[1], built.home[2]],
            "items": [_simple_item(it, j + 1) for j, it in enumerate(items)],
        },
        "geoFence": {"version": 2, "circles": circles, "polygons": polygons},
        "rallyPoints": {"version": 2, "points": [[_deg(r.x), _deg(r.y), r.z] for r in fp.rally]},
        # Not QGC's (it ignores the key): what a .plan cannot hold, so `gcs import` reads it back exactly.
        "planner": planner_block(mission, _task_items(up.tasks, mission, items)),
    }
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def _task_items(tasks: list[str], mission: Mission, items: list[MissionItem]) -> dict[str, int]:
    """Task id -> doJumpId of the NAV_WAYPOINT that serves it (the builder puts it at the task exactly)."""
    frame = LocalFrame.of(mission.origin)
    where = {t.id: t.position for t in mission.tasks}
    out: dict[str, int] = {}
    start = 0
    for tid in tasks:
        g = frame.to_geodetic(np.asarray(where[tid], dtype=np.float64))
        e7 = (to_e7(float(g[0])), to_e7(float(g[1])))
        for j in range(start, len(items)):
            it = items[j]
            if it.command == Cmd.NAV_WAYPOINT and (it.x, it.y) == e7:
                out[tid] = j + 1
                start = j + 1
                break
    return out


def _wpl(plan: Plan, mission: Mission, uav: str, options: BuildOptions | None) -> str:
    up = next(u for u in plan.uavs if u.uav == uav)
    built = build_mission(up, mission, None, options)
    items = built.items[1:] if built.autopilot == "ardupilot" else built.items
    lines = ["QGC WPL 110"]
    lat, lon, alt = built.home
    lines.append("\t".join(["0", "1", "0", "16", "0", "0", "0", "0", f"{lat:.7f}", f"{lon:.7f}", f"{alt:.3f}",
                            "1"]))
    for k, it in enumerate(items, start=1):
        positional = it.frame != Frame.MISSION
        x = f"{_deg(it.x):.7f}" if positional else f"{it.x}"
        y = f"{_deg(it.y):.7f}" if positional else f"{it.y}"
        params = ["0" if math.isnan(p) else f"{p:.8g}" for p in it.params]
        lines.append("\t".join([str(k), "0", str(_qgc_frame(it.frame)), str(int(it.command)), *params, x, y,
                                f"{it.z:.3f}", str(it.autocontinue)]))
    return "\n".join(lines) + "\n"


def _lonlatalt(frame: LocalFrame, pts: np.ndarray) -> list[list[float]]:
    g = frame.to_geodetic(np.asarray(pts, dtype=np.float64).reshape(-1, 3))
    return [[round(float(q[1]), 8), round(float(q[0]), 8), round(frame.alt0 + float(p[2]), 3)]
            for q, p in zip(g, np.asarray(pts).reshape(-1, 3), strict=True)]


def _geojson(plan: Plan, mission: Mission) -> str:
    frame = LocalFrame.of(mission.origin)
    feats: list[JsonObject] = []

    def feature(geom: JsonObject, **props: JsonValue) -> None:
        feats.append({"type": "Feature", "geometry": geom, "properties": props})

    positions = {t.id: t.position for t in mission.tasks}
    feature({"type": "Point", "coordinates": _lonlatalt(frame, np.array(mission.depot.position))[0]},
            kind="depot", position=list(mission.depot.position))  # both forms: WGS84 and local metres
    for t in mission.tasks:
        feature({"type": "Point", "coordinates": _lonlatalt(frame, np.array(t.position))[0]},
                kind="task", id=t.id, service_time=t.service_time, position=list(t.position))
    for up in plan.uavs:
        route = [mission.depot.position, *(positions[t] for t in up.tasks if t in positions), mission.depot.position]
        feature({"type": "LineString", "coordinates": _lonlatalt(frame, np.array(route))},
                kind="route", uav=up.uav, tasks=up.tasks)
        if up.trajectory is not None:
            feature({"type": "LineString", "coordinates": _lonlatalt(frame, np.array(up.trajectory.position))},
                    kind="trajectory", uav=up.uav, duration=up.trajectory.t[-1] - up.trajectory.t[0])
    for k, o in enumerate(mission.obstacles):
        base, top = footprint(o)
        for name, geom in (("obstacle", base), ("inflated", base.buffer(mission.safety_margin))):
            ring = np.array([[x, y, 0.0] for x, y in geom.exterior.coords])
            coords = [[c[0], c[1]] for c in _lonlatalt(frame, ring)]
            feature({"type": "Polygon", "coordinates": [coords]}, kind=name, id=obstacle_name(o, k),
                    shape=o.kind, top=top)
    return json.dumps({"type": "FeatureCollection", "features": feats}, indent=1) + "\n"


def _csv(plan: Plan, mission: Mission) -> str:
    frame = LocalFrame.of(mission.origin)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["uav", "t", "x", "y", "z", "vx", "vy", "vz", "lat", "lon", "alt_amsl"])
    for up in plan.uavs:
        if up.trajectory is None:
            continue
        p = np.asarray(up.trajectory.position, dtype=np.float64)
        g = frame.to_geodetic(p)
        for t, q, v, ll in zip(up.trajectory.t, p, up.trajectory.velocity, g, strict=True):
            w.writerow([up.uav, f"{t:.3f}", *(f"{c:.3f}" for c in q), *(f"{c:.3f}" for c in v),
                        f"{ll[0]:.8f}", f"{ll[1]:.8f}", f"{frame.alt0 + q[2]:.3f}"])
    return out.getvalue()
