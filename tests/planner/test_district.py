"""A city district from GeoJSON planned end to end, the plan certified independently with shapely.

The independent check rebuilds every footprint from the GeoJSON itself (pymap3d, shapely polygons
with their holes, no splitting) and measures each flown trajectory sample and each raw-path point
(every 0.25 m) against it: the exact distance from a point to a vertical prism is the hypotenuse
of the footprint's 2D distance and the vertical gap.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pymap3d
import pytest
import shapely
from shapely.geometry import Point, Polygon

from planner.context import PlanContext
from planner.parallel import ProcessPool
from planner.pipeline import plan_mission
from planner.scenarios import district_mission
from planner.validation import validate_mission


def _local(lon: float, lat: float, origin: dict[str, float]) -> tuple[float, float]:
    e, n, _ = pymap3d.geodetic2enu(lat, lon, origin["alt"], origin["lat"], origin["lon"], origin["alt"])
    return float(e), float(n)


def independent_solids(data: dict[str, Any], origin: dict[str, float]) -> list[tuple[Any, float, float]]:
    """(shapely footprint with holes, bottom, top) of every feature, straight from the GeoJSON."""
    out: list[tuple[Any, float, float]] = []
    for f in data["geojson"]["features"]:
        g, p = f["geometry"], f["properties"]
        if g["type"] == "Point":
            x, y = _local(*g["coordinates"][:2], origin)
            out.append((Point(x, y).buffer(p["radius"], quad_segs=64), float(p.get("floor", 0)), 10_000.0))
            continue
        polys = [g["coordinates"]] if g["type"] == "Polygon" else g["coordinates"]
        shape = shapely.make_valid(shapely.union_all([
            Polygon([_local(*c, origin) for c in rings[0]], [[_local(*c, origin) for c in r] for r in rings[1:]])
            for rings in polys]))
        if p.get("kind") == "no_fly_zone":
            lo, hi = float(p.get("floor", 0)), float(p.get("ceiling", 10_000))
        else:
            levels = float(p["building:levels"]) if "building:levels" in p else None
            hi = float(str(p["height"]).split()[0]) if "height" in p else 3.0 * (levels or 0)
            lo = float(p.get("min_height", 0))
        out.append((shape, lo, hi))
    return out


def worst_clearance(points: np.ndarray, solids: list[tuple[Any, float, float]], reach: float) -> float:
    """The smallest exact distance from the points to the solids (only those within ``reach`` matter)."""
    tree = shapely.STRtree([s for s, _, _ in solids])
    pi, sj = tree.query(shapely.points(points[:, :2]), predicate="dwithin", distance=reach)
    worst = math.inf
    for i, j in zip(pi.tolist(), sj.tolist(), strict=True):
        shape, lo, hi = solids[j]
        x, y, z = points[i]
        d2 = shape.distance(Point(x, y))
        dz = max(lo - z, z - hi, 0.0)
        worst = min(worst, -1.0 if d2 == 0.0 and dz == 0.0 else math.hypot(d2, dz))
    return worst


def densify(line: np.ndarray, step: float) -> np.ndarray:
    out = [line[:1]]
    for a, b in itertools.pairwise(line):
        k = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
        out.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.vstack(out)


def plan_and_certify(n_buildings: int, n_tasks: int, n_uavs: int) -> None:
    data = district_mission(3, n_buildings=n_buildings, n_tasks=n_tasks, n_uavs=n_uavs)
    report = validate_mission(data)
    assert report.ok, [str(p) for p in report.errors]
    mission = report.mission
    assert mission is not None
    assert len(mission.obstacles) > n_buildings  # courtyards and multipolygons became several prisms
    assert any(p.kind == "repaired" for p in report.problems)  # the district's bow ties
    origin = mission.origin.model_dump()
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(2)))
    assert plan.unassigned == [] and sorted(t for u in plan.uavs for t in u.tasks) == sorted(
        t.id for t in mission.tasks)
    assert 0 < plan.timings["stage1.corridor_obstacles"] < len(mission.obstacles) / 2  # far footprints left out
    solids = independent_solids(data, origin)
    margin = mission.safety_margin
    samples = np.vstack([np.asarray(u.trajectory.position) for u in plan.uavs if u.trajectory is not None])
    raw = np.vstack([densify(np.asarray(leg.raw_path), 0.25) for u in plan.uavs for leg in u.legs])
    # Take-off and landing at the depot are on the ground by design; everything else keeps the margin.
    depot = np.asarray(mission.depot.position)
    away = np.linalg.norm(samples[:, :2] - depot[:2], axis=1) > 1e-6
    assert worst_clearance(samples[away], solids, margin) >= margin - 1e-6
    assert worst_clearance(raw, solids, margin) >= margin - 1e-6
    # Plans keep both forms: every node's WGS84 position maps back onto its local one.
    for node in plan.nodes:
        x, y = _local(node.lon, node.lat, origin)
        assert math.hypot(x - node.position[0], y - node.position[1]) < 0.01


def test_a_district_is_planned_and_certified_independently() -> None:
    plan_and_certify(n_buildings=1500, n_tasks=8, n_uavs=2)


@pytest.mark.slow
def test_a_5000_footprint_district_is_planned_and_certified_independently() -> None:
    plan_and_certify(n_buildings=5000, n_tasks=12, n_uavs=3)
