"""The flown-vs-planned report and the track exports (CSV, GeoJSON), from the vehicles' own positions.

Per vehicle: the largest distance of an airborne sample from the planned trajectory, the flown against
the planned duration, each task's arrival against the plan's; for the fleet: the closest approach between
two airborne vehicles at the same instant and the closest approach of any flown sample to an obstacle.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from gcs.flights.store import Sample
from gcs.jsontypes import JsonObject
from planner.model import Mission, Plan, Trajectory

FloatArray = NDArray[np.float64]


def polyline_distance(points: FloatArray, line: FloatArray) -> FloatArray:
    """Distance of each point [N, 3] to the polyline [K, 3] (nearest segment)."""
    if len(line) == 1:
        return np.asarray(np.linalg.norm(points - line[0], axis=1))
    best = np.full(len(points), np.inf)
    a, b = line[:-1], line[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    for s in range(0, len(points), 256):
        p = points[s:s + 256, None, :]
        w = np.clip(np.einsum("nkj,kj->nk", p - a, ab) / denom, 0.0, 1.0)
        d = np.linalg.norm(p - (a + w[..., None] * ab), axis=2).min(axis=1)
        best[s:s + 256] = d
    return best


def planned_arrivals(traj: Trajectory, mission: Mission, tasks: Sequence[str]) -> dict[str, float]:
    """Mission-clock time at which the planned trajectory comes closest to each of its tasks, in order."""
    t, p = np.asarray(traj.t), np.asarray(traj.position)
    where = {task.id: np.asarray(task.position, dtype=np.float64) for task in mission.tasks}
    out: dict[str, float] = {}
    k0 = 0
    for tid in tasks:
        if tid not in where:
            continue
        d = np.linalg.norm(p[k0:] - where[tid], axis=1)
        k = k0 + int(np.argmin(d))
        out[tid] = float(t[k])
        k0 = k
    return out


def _track(samples: Sequence[Sample], airborne_above: float, ground: float) -> tuple[FloatArray, FloatArray]:
    t = np.asarray([s.t for s in samples], dtype=np.float64)
    p = np.asarray([[s.x, s.y, s.z] for s in samples], dtype=np.float64).reshape(-1, 3)
    keep = p[:, 2] - ground > airborne_above if len(p) else np.zeros(0, dtype=bool)
    return t[keep], p[keep]


def closest_between(tracks: Mapping[str, tuple[FloatArray, FloatArray]], step: float = 0.5
                    ) -> tuple[float | None, tuple[str, str] | None, float | None]:
    """Closest approach of two airborne vehicles at one instant (tracks resampled on a shared clock)."""
    best: tuple[float | None, tuple[str, str] | None, float | None] = (None, None, None)
    names = sorted(u for u, (t, _) in tracks.items() if len(t) >= 2)
    for i, a in enumerate(names):
        ta, pa = tracks[a]
        for b in names[i + 1:]:
            tb, pb = tracks[b]
            lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
            if hi <= lo:
                continue
            grid = np.arange(lo, hi, step)
            qa = np.stack([np.interp(grid, ta, pa[:, k]) for k in range(3)], axis=1)
            qb = np.stack([np.interp(grid, tb, pb[:, k]) for k in range(3)], axis=1)
            # only instants where both were really flying near that time (no interpolation across gaps)
            ok = (_gap(grid, ta) < 2 * step + 1.0) & (_gap(grid, tb) < 2 * step + 1.0)
            if not ok.any():
                continue
            d = np.linalg.norm(qa - qb, axis=1)[ok]
            k = int(np.argmin(d))
            if best[0] is None or d[k] < best[0]:
                best = (float(d[k]), (a, b), float(grid[ok][k]))
    return best


def _gap(grid: FloatArray, t: FloatArray) -> FloatArray:
    """Seconds from each grid instant to the nearest sample of a track."""
    k = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    return np.asarray(np.minimum(np.abs(grid - t[k - 1]), np.abs(t[k] - grid)))


def flight_report(plan: Plan, mission: Mission, samples: Sequence[Sample], reached: Mapping[str, Mapping[str, float]],
                  airborne_above: float = 1.0) -> JsonObject:
    """The report: per vehicle deviation and timing, fleet separation and obstacle clearance."""
    from planner.world import World

    ground = float(mission.depot.position[2])
    by_uav: dict[str, list[Sample]] = {}
    for s in samples:
        by_uav.setdefault(s.uav, []).append(s)
    tracks = {u: _track(sorted(v, key=lambda s: s.t), airborne_above, ground) for u, v in by_uav.items()}
    plans = {u.uav: u for u in plan.uavs}
    vehicles: JsonObject = {}
    world = World.from_mission(mission) if mission.obstacles else None
    worst_clear: tuple[float, str] | None = None
    for uav, (t, p) in tracks.items():
        up = plans.get(uav)
        entry: JsonObject = {"samples": len(by_uav[uav]), "airborne_samples": len(t)}
        if up is not None and up.trajectory is not None and len(t):
            line = np.asarray(up.trajectory.position, dtype=np.float64)
            entry["max_deviation"] = round(float(polyline_distance(p, line).max()), 3)
            planned = float(up.trajectory.t[-1] - up.trajectory.t[0])
            entry["planned_duration"] = round(planned, 2)
            entry["flown_airborne_duration"] = round(float(t[-1] - t[0]), 2)
            entry["departure_error"] = round(float(t[0] - up.trajectory.t[0]), 2)
            arrivals = planned_arrivals(up.trajectory, mission, up.tasks)
            errs = {tid: round(reached.get(uav, {})[tid] - at, 2) for tid, at in arrivals.items()
                    if tid in reached.get(uav, {})}
            entry["task_time_error"] = errs
            entry["max_task_time_error"] = max((abs(e) for e in errs.values()), default=None)
            entry["tasks_reached"] = len(errs)
            entry["tasks_planned"] = len(arrivals)
        if world is not None and len(p):
            c = float(world.clearance(p).min())
            entry["min_obstacle_clearance"] = round(c, 3)
            if worst_clear is None or c < worst_clear[0]:
                worst_clear = (c, uav)
        vehicles[uav] = entry
    d, pair, at = closest_between(tracks)
    return {
        "vehicles": vehicles,
        "closest_approach": None if d is None else {"distance": round(d, 3), "uavs": list(pair or ()),
                                                     "t": round(at or 0.0, 2)},
        "closest_to_obstacles": None if worst_clear is None else {"distance": round(worst_clear[0], 3),
                                                                  "uav": worst_clear[1]},
        "safety_margin": mission.safety_margin,
    }


CSV_FIELDS = ("uav", "t", "lat", "lon", "alt", "x", "y", "z", "mode", "armed")


def tracks_csv(samples: Sequence[Sample]) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for s in samples:
        w.writerow([s.uav, f"{s.t:.3f}", f"{s.lat:.8f}", f"{s.lon:.8f}", f"{s.alt:.3f}", f"{s.x:.3f}", f"{s.y:.3f}",
                    f"{s.z:.3f}", s.mode or "", "" if s.armed is None else int(s.armed)])
    return out.getvalue()


def tracks_geojson(samples: Sequence[Sample], flight_id: str) -> str:
    by_uav: dict[str, list[Sample]] = {}
    for s in samples:
        by_uav.setdefault(s.uav, []).append(s)
    features = [{
        "type": "Feature",
        "properties": {"uav": uav, "flight": flight_id, "t": [round(s.t, 3) for s in v], "kind": "flown"},
        "geometry": {"type": "LineString", "coordinates": [[s.lon, s.lat, s.alt] for s in v]},
    } for uav, v in sorted(by_uav.items()) if len(v) >= 2]
    return json.dumps({"type": "FeatureCollection", "features": features})


def finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x
