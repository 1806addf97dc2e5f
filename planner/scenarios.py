"""Seeded, deterministic missions like the paper's experiments (section 4).

A 1000 x 1000 x 300 m city: a grid of blocks separated by corridors, each block holding a
building-like box, an extruded polygon, a vertical cylinder ('protected volume') or nothing (a
park). The presets past the paper's sizes (1,000 and 2,000 tasks) keep the paper's block pitch and
task density on a larger square (2.0 km and 2.86 km a side), so the city reads the same.
A ground depot in a corridor, N tasks in free space at varied heights with service times,
and M heterogeneous UAVs in 2 to 4 classes whose endurance budgets bind for the slower classes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon

from planner.model import (
    UAV,
    Bounds,
    BoxObstacle,
    CylinderObstacle,
    Depot,
    Mission,
    Objective,
    Obstacle,
    Origin,
    PrismObstacle,
    Task,
)
from planner.settings import PlannerSettings


@dataclass(frozen=True)
class Preset:
    """The size of a generated mission."""

    n_tasks: int
    n_uavs: int
    blocks: int = 7  # blocks per side of the city grid
    beta: float = 0.6  # eq. 6; the paper's value
    size: float = 1000.0  # metres a side of the square city


PRESETS: dict[str, Preset] = {
    # The demo weights makespan more, so its small fleet shares the work and shows several routes.
    "demo": Preset(n_tasks=8, n_uavs=3, blocks=4, beta=3.0),
    "paper-60-6": Preset(60, 6),
    "paper-120-12": Preset(120, 12),
    "paper-240-24": Preset(240, 24),
    # Past the paper: the same pitch (1000/7 m) and about the same tasks per km^2 as paper-240-24.
    "paper-1000-100": Preset(1000, 100, blocks=14, size=2000.0),
    "paper-2000-200": Preset(2000, 200, blocks=20, size=20 * 1000.0 / 7),
}


@dataclass(frozen=True)
class UavClass:
    """A vehicle class: its limits and how much slack its endurance budget has."""

    name: str
    max_speed: float
    max_accel: float
    max_climb_rate: float
    max_descent_rate: float
    max_curvature: float
    budget_factor: float
    autopilot: str


CLASSES = (
    UavClass("racer", 18.0, 5.0, 6.0, 4.0, 0.20, 1.35, "px4"),
    UavClass("survey", 14.0, 4.0, 5.0, 3.0, 0.15, 1.55, "ardupilot"),
    UavClass("heavy", 10.0, 2.5, 3.0, 2.0, 0.10, 1.25, "px4"),
    UavClass("long-range", 12.0, 3.0, 4.0, 3.0, 0.12, 2.2, "ardupilot"),
)

SCENARIO_ORIGIN = Origin(lat=47.397742, lon=8.545594, alt=488.0)
"""Where the synthetic city is placed unless the caller says otherwise; written into every mission."""

SIZE = 1000.0
HEIGHT = 300.0
MARGIN = 5.0
TASK_CLEARANCE = MARGIN + 4.0  # room around a task so paths can leave it in several directions


def preset_of(name: str) -> Preset:
    """A named preset, or any size as ``paper-N-M`` (N tasks, M UAVs) for scaling studies."""
    if name in PRESETS:
        return PRESETS[name]
    parts = name.split("-")
    if len(parts) == 3 and parts[0] == "paper" and parts[1].isdigit() and parts[2].isdigit():
        n, m = int(parts[1]), int(parts[2])
        if 1 <= n <= 5000 and 1 <= m <= 500:
            return Preset(n, m)
    raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)} or paper-N-M")


def generate(preset: str, seed: int, origin: Origin = SCENARIO_ORIGIN) -> Mission:
    """The mission of ``preset`` for ``seed`` at ``origin``: identical for identical arguments.

    The origin is part of the generated mission (explicit in its JSON), never a silent default.
    """
    p = preset_of(preset)
    rng = np.random.default_rng([seed, p.n_tasks, p.n_uavs])
    obstacles = _city(rng, p.blocks, p.size)
    footprints = [_footprint(o) for o in obstacles]
    depot = _depot(obstacles, footprints, p.blocks, p.size)
    tasks = _tasks(rng, p.n_tasks, obstacles, footprints, depot, p.size)
    fleet = _fleet(rng, p.n_uavs, tasks, depot, p.size)
    return Mission(
        name=f"{preset}-seed{seed}",
        origin=origin,
        bounds=Bounds(min=(0.0, 0.0, 0.0), max=(_r(p.size), _r(p.size), HEIGHT)),
        safety_margin=MARGIN,
        depot=Depot(position=depot),
        tasks=tasks,
        obstacles=obstacles,
        fleet=fleet,
        objective=Objective(beta=p.beta),
        planner=PlannerSettings(seed=seed),
    )


def _r(x: float) -> float:
    return round(float(x), 1)


def _city(rng: np.random.Generator, blocks: int, size: float = SIZE) -> list[Obstacle]:
    """One obstacle (or a park) per block of a ``blocks`` x ``blocks`` grid with corridors."""
    pitch = size / blocks
    street = pitch * 0.3
    obstacles: list[Obstacle] = []
    centre_block = blocks // 2
    for bi in range(blocks):
        for bj in range(blocks):
            if bi == centre_block and bj == centre_block:
                continue  # the depot's square stays open
            kind = rng.choice(["box", "box", "prism", "cylinder", "park"])
            x0, y0 = bi * pitch + street / 2, bj * pitch + street / 2
            w = pitch - street
            height = _r(rng.uniform(40, 180))
            if kind == "box":
                sx, sy = rng.uniform(0.6, 1.0, 2) * w
                ox, oy = rng.uniform(0, 1, 2) * (w - np.array([sx, sy]))
                obstacles.append(
                    BoxObstacle(
                        id=f"bldg-{bi}-{bj}",
                        min=(_r(x0 + ox), _r(y0 + oy), 0.0),
                        max=(_r(x0 + ox + sx), _r(y0 + oy + sy), height),
                    )
                )
            elif kind == "prism":
                obstacles.append(
                    PrismObstacle(
                        id=f"block-{bi}-{bj}", polygon=_l_shape(rng, x0, y0, w), z_min=0.0, z_max=height
                    )
                )
            elif kind == "cylinder":
                radius = _r(rng.uniform(0.25, 0.45) * w)
                tall = rng.uniform() < 0.4
                z_min = 0.0 if tall or rng.uniform() < 0.5 else _r(rng.uniform(30, 80))
                obstacles.append(
                    CylinderObstacle(
                        id=f"zone-{bi}-{bj}",
                        center=(_r(x0 + w / 2), _r(y0 + w / 2)),
                        radius=radius,
                        z_min=z_min,
                        z_max=HEIGHT if tall else _r(z_min + height),
                    )
                )
    return obstacles


def _l_shape(rng: np.random.Generator, x0: float, y0: float, w: float) -> list[tuple[float, float]]:
    """A non-convex L-shaped footprint in a random one of four orientations."""
    a, b = rng.uniform(0.35, 0.6, 2) * w
    pts = np.array([[0, 0], [w, 0], [w, b], [a, b], [a, w], [0, w]], dtype=float)
    turns = int(rng.integers(4))
    c = w / 2
    for _ in range(turns):
        pts = np.column_stack([c - (pts[:, 1] - c), pts[:, 0]])
    return [(_r(x0 + x), _r(y0 + y)) for x, y in pts]


def _footprint(o: Obstacle) -> Polygon | Point:
    if isinstance(o, BoxObstacle):
        return Polygon(
            [(o.min[0], o.min[1]), (o.max[0], o.min[1]), (o.max[0], o.max[1]), (o.min[0], o.max[1])]
        )
    if isinstance(o, PrismObstacle):
        return Polygon(o.polygon)
    if isinstance(o, CylinderObstacle):
        return Point(o.center).buffer(o.radius, quad_segs=64)
    raise TypeError(f"scenarios do not generate {o.kind} obstacles")


def _z_range(o: Obstacle) -> tuple[float, float]:
    if isinstance(o, BoxObstacle):
        return o.min[2], o.max[2]
    if isinstance(o, PrismObstacle | CylinderObstacle):
        return o.z_min, o.z_max
    raise TypeError(f"scenarios do not generate {o.kind} obstacles")


def _clearance(
    p: tuple[float, float, float], obstacles: list[Obstacle], footprints: list[Polygon | Point]
) -> float:
    """Distance from p to the nearest obstacle (0 inside); exact for extrusions."""
    best = math.inf
    pt = Point(p[0], p[1])
    for o, fp in zip(obstacles, footprints, strict=True):
        z_lo, z_hi = _z_range(o)
        dz = max(z_lo - p[2], 0.0, p[2] - z_hi)
        dxy = fp.distance(pt)
        best = min(best, math.hypot(dxy, dz))
    return best


def _depot(
    obstacles: list[Obstacle], footprints: list[Polygon | Point], blocks: int, size: float = SIZE
) -> tuple[float, float, float]:
    pitch = size / blocks
    c = (blocks // 2 + 0.5) * pitch
    depot = (_r(c), _r(c), 0.0)
    if _clearance(depot, obstacles, footprints) < TASK_CLEARANCE:
        raise AssertionError("generated depot is not in free space")  # the centre block is kept open
    return depot


def _tasks(
    rng: np.random.Generator,
    n: int,
    obstacles: list[Obstacle],
    footprints: list[Polygon | Point],
    depot: tuple[float, float, float],
    size: float = SIZE,
) -> list[Task]:
    tasks: list[Task] = []
    edge = 20.0
    while len(tasks) < n:
        x, y = rng.uniform(edge, size - edge, 2)
        z = rng.uniform(15.0, 150.0)
        p = (_r(x), _r(y), _r(z))
        if math.dist(p[:2], depot[:2]) < 30.0:
            continue
        if _clearance(p, obstacles, footprints) < TASK_CLEARANCE:
            continue
        service = _r(rng.choice([0.0, rng.uniform(5, 20), rng.uniform(20, 60)], p=[0.15, 0.5, 0.35]))
        tasks.append(Task(id=f"t{len(tasks) + 1:03d}", position=p, service_time=service))
    return tasks


def _fleet(
    rng: np.random.Generator, m: int, tasks: list[Task], depot: tuple[float, float, float], size: float = SIZE
) -> list[UAV]:
    """M UAVs over 2-4 classes; budgets from a per-UAV workload estimate times the class slack."""
    n_classes = min(4, max(2, m // 3))
    classes = CLASSES[:n_classes]
    pos = np.array([t.position for t in tasks])
    service = sum(t.service_time for t in tasks)
    # Beardwood-Halton-Hammersley tour estimate, plus one depot round trip per UAV, plus detours.
    travel = (0.7124 * math.sqrt(len(tasks) * size * size) + m * 2 * 0.35 * size) * 1.25
    mean_speed = float(np.mean([c.max_speed for c in classes]))
    per_uav = (service + travel / mean_speed) / m
    far = float(np.max(np.linalg.norm(pos - np.array(depot), axis=1)))
    fleet: list[UAV] = []
    for k in range(m):
        c = classes[k % n_classes]
        sortie = 2 * 1.5 * far / c.max_speed + 60.0 + 2 * HEIGHT / c.max_descent_rate
        budget = max(c.budget_factor * per_uav, sortie) * rng.uniform(0.97, 1.03)
        fleet.append(
            UAV(
                id=f"uav{k + 1:02d}",
                max_speed=c.max_speed,
                max_accel=c.max_accel,
                max_climb_rate=c.max_climb_rate,
                max_descent_rate=c.max_descent_rate,
                max_curvature=c.max_curvature,
                endurance=_r(budget),
                autopilot="px4" if c.autopilot == "px4" else "ardupilot",
            )
        )
    return fleet


# ----------------------------------------------------------------------------------------------
# A city district as GeoJSON (what an OpenStreetMap export of building footprints looks like)


def _no_fly_zones(n_buildings: int, pitch: float) -> dict[str, tuple[float, float, float]]:
    """Centre (local x, y) and radius of the district's no-fly zones (two polygons, a circle)."""
    extent = (_district_side(n_buildings) // 2) * pitch
    return {"nfz-a": (0.6 * extent, 0.6 * extent, 40.0), "nfz-b": (-0.6 * extent, 0.5 * extent, 30.0),
            "nfz-heliport": (-0.5 * extent, -0.55 * extent, 60.0)}


def _district_side(n_buildings: int) -> int:
    """Blocks per side of a district of ``n_buildings`` (about 4.5 buildings a block)."""
    return math.ceil(math.sqrt(n_buildings / 4.5))


def district_geojson(
    seed: int, n_buildings: int = 5000, origin: Origin = SCENARIO_ORIGIN, pitch: float = 70.0
) -> dict[str, Any]:
    """A FeatureCollection of ``n_buildings`` footprints around ``origin``, [lon, lat] as GeoJSON says.

    Square blocks of ``pitch`` metres with 16 m streets, the origin at a street crossing in the
    middle. Each block holds 4 to 12 buildings (rectangles, L shapes; big ones with a courtyard hole);
    heights as ``height`` (6 - 60 m), ``building:levels`` only, or both; some ``min_height`` bridges
    over the ground; about 1 % of the rings are self-intersecting (bow ties, as dirty exports have) and
    some buildings are MultiPolygons. Plus two no-fly polygons and a no-fly circle with floor / ceiling.
    Deterministic for ``seed``.
    """
    from planner.geo import GeoFrame

    rng = np.random.default_rng([seed, n_buildings, 15])
    frame = GeoFrame(origin.lat, origin.lon, origin.alt)
    street = 16.0
    side = _district_side(n_buildings)
    half = side // 2
    rings_xy: list[list[list[NDArray[np.float64]]]] = []
    props_all: list[dict[str, Any]] = []
    count = 0
    order = sorted(((i, j) for i in range(-half, side - half) for j in range(-half, side - half)),
                   key=lambda ij: (abs(ij[0] + 0.5) + abs(ij[1] + 0.5), ij))
    for bi, bj in order:
        if count >= n_buildings:
            break
        x0, y0 = bi * pitch + street / 2, bj * pitch + street / 2
        count = _fill_block(rng, x0, y0, pitch - street, count, n_buildings, rings_xy, props_all)
    feats = _building_features(frame, rings_xy, props_all)
    feats += _no_fly_features(frame, n_buildings, pitch)
    return {"type": "FeatureCollection", "features": feats}


def _fill_block(rng: np.random.Generator, x0: float, y0: float, w: float, count: int, n_buildings: int,
                rings_xy: list[list[list[NDArray[np.float64]]]], props_all: list[dict[str, Any]]) -> int:
    """One ``w`` m square block at (x0, y0): a 2x2 or 3x3 grid of lots, each a building or (12 %) a yard,
    appended to ``rings_xy`` / ``props_all`` until ``n_buildings``; returns the new building count."""
    per_side = int(rng.integers(2, 4))
    cell = w / per_side
    for ci in range(per_side):
        for cj in range(per_side):
            if count >= n_buildings:
                break
            if rng.uniform() < 0.12:
                continue  # a yard
            cx0, cy0 = x0 + ci * cell, y0 + cj * cell
            inset = rng.uniform(0.5, 2.5, 4)
            xa, ya = cx0 + inset[0], cy0 + inset[1]
            xb, yb = cx0 + cell - inset[2], cy0 + cell - inset[3]
            polys = _building_shape(rng, xa, ya, xb, yb)
            props = _building_properties(rng, count)
            rings_xy.append(polys)
            props_all.append(props)
            count += 1
    return count


Rings = list[list[NDArray[np.float64]]]
"""One building's polygons, each an outer ring and its holes ((k, 2) local metres, not closed)."""


def _building_shape(rng: np.random.Generator, xa: float, ya: float, xb: float, yb: float) -> Rings:
    """A building on the lot [xa, xb] x [ya, yb]: a courtyard, an L, two wings, a bow tie or a box."""
    shape = rng.uniform()
    if shape < 0.15 and min(xb - xa, yb - ya) > 14:
        # a courtyard building: an outer ring with a hole
        hx, hy = (xa + xb) / 2, (ya + yb) / 2
        r = min(xb - xa, yb - ya) * rng.uniform(0.15, 0.3)
        outer = np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]])
        hole = np.array([[hx - r, hy - r], [hx - r, hy + r], [hx + r, hy + r], [hx + r, hy - r]])
        return [[outer, hole]]
    elif shape < 0.35:
        a, b = xa + (xb - xa) * rng.uniform(0.4, 0.7), ya + (yb - ya) * rng.uniform(0.4, 0.7)
        return [[np.array([[xa, ya], [xb, ya], [xb, b], [a, b], [a, yb], [xa, yb]])]]
    elif shape < 0.40:
        # two wings as one MultiPolygon
        mid = (xa + xb) / 2
        return [[np.array([[xa, ya], [mid - 1, ya], [mid - 1, yb], [xa, yb]])],
                 [np.array([[mid + 1, ya], [xb, ya], [xb, yb], [mid + 1, yb]])]]
    elif shape < 0.41:
        return [[np.array([[xa, ya], [xb, yb], [xb, ya], [xa, yb]])]]  # a bow tie (invalid)
    else:
        return [[np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]])]]


def _building_properties(rng: np.random.Generator, count: int) -> dict[str, Any]:
    """OSM-like tags: ``height`` (number or string), ``building:levels``, or both; rarely ``min_height``."""
    tag = rng.uniform()
    levels = int(rng.integers(2, 16))
    props: dict[str, Any] = {"id": f"way/{100000 + count}", "building": "yes"}
    if tag < 0.5:
        props["height"] = _r(rng.uniform(6, 60))
    elif tag < 0.8:
        props["building:levels"] = levels
    else:
        props["height"] = f"{levels * 3.2:.1f}"  # OSM strings
        props["building:levels"] = str(levels)
    if rng.uniform() < 0.01:
        props["min_height"] = 5.0
        props["height"] = max(float(props.get("height", 0) or 0), 12.0)
    return props


def _building_features(frame: Any, rings_xy: list[Rings], props_all: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The buildings as GeoJSON features, [lon, lat], every vertex converted in one call."""
    feats: list[dict[str, Any]] = []
    # All vertices converted at once.
    flat = np.vstack([r for polys in rings_xy for rings in polys for r in rings])
    g = frame.to_geodetic(np.column_stack([flat, np.zeros(len(flat))]))
    k = 0
    for polys, props in zip(rings_xy, props_all, strict=True):
        coords: list[list[list[list[float]]]] = []
        for rings in polys:
            out_rings = []
            for r in rings:
                ll = g[k : k + len(r)]
                k += len(r)
                ring = [[round(float(q[1]), 8), round(float(q[0]), 8)] for q in ll]
                out_rings.append([*ring, ring[0]])  # GeoJSON rings are closed
            coords.append(out_rings)
        geom = {"type": "Polygon", "coordinates": coords[0]} if len(coords) == 1 else {
            "type": "MultiPolygon", "coordinates": coords}
        feats.append({"type": "Feature", "geometry": geom, "properties": props})
    return feats


def _no_fly_features(frame: Any, n_buildings: int, pitch: float) -> list[dict[str, Any]]:
    """Two no-fly polygons (floor 0, ceiling 150 m) and the heliport's no-fly circle."""
    feats: list[dict[str, Any]] = []
    zones = _no_fly_zones(n_buildings, pitch)
    for name, (zx, zy, rad) in list(zones.items())[:2]:
        pts = [[zx + rad * math.cos(a), zy + rad * math.sin(a), 0.0] for a in np.linspace(0, 2 * math.pi, 9)[:-1]]
        ll = frame.to_geodetic(np.asarray(pts))
        ring = [[round(float(q[1]), 8), round(float(q[0]), 8)] for q in ll]
        feats.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]},
                      "properties": {"kind": "no_fly_zone", "id": name, "floor": 0, "ceiling": 150}})
    hx, hy, _ = zones["nfz-heliport"]
    c = frame.to_geodetic(np.array([hx, hy, 0.0]))
    feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(c[1]), float(c[0])]},
                  "properties": {"kind": "no_fly_zone", "id": "nfz-heliport", "radius": 60.0, "floor": 0}})
    return feats


def district_mission(
    seed: int, n_buildings: int = 5000, n_tasks: int = 12, n_uavs: int = 3, spread: float = 300.0,
    origin: Origin = SCENARIO_ORIGIN,
) -> dict[str, Any]:
    """A mission over ``district_geojson``: depot at the origin's street crossing, tasks in the streets
    within ``spread`` metres of it (geographic, relative altitudes), the whole district as GeoJSON."""
    from planner.geo import GeoFrame

    rng = np.random.default_rng([seed, n_tasks, 16])
    frame = GeoFrame(origin.lat, origin.lon, origin.alt)
    pitch = 70.0
    zones = _no_fly_zones(n_buildings, pitch).values()
    crossings = [(i * pitch, j * pitch) for i in range(-6, 7) for j in range(-6, 7)
                 if 0 < math.hypot(i * pitch, j * pitch) <= spread
                 and all(math.hypot(i * pitch - zx, j * pitch - zy) > r + 15.0 for zx, zy, r in zones)]
    pick = rng.choice(len(crossings), size=min(n_tasks, len(crossings)), replace=False)
    tasks = []
    for k, idx in enumerate(sorted(int(i) for i in pick)):
        x, y = crossings[idx]
        g = frame.to_geodetic(np.array([x, y, 0.0]))
        tasks.append({"id": f"t{k:02d}", "service_time": float(rng.choice([0.0, 5.0, 10.0])),
                      "position": {"lat": float(g[0]), "lon": float(g[1]), "alt": _r(rng.uniform(8, 40)),
                                   "alt_ref": "relative"}})
    fleet = [{"id": f"uav{u + 1}", "max_speed": 10.0 + 2 * u, "max_accel": 3.0, "max_climb_rate": 4.0,
              "max_descent_rate": 3.0, "max_curvature": 0.15, "endurance": 1800.0,
              "autopilot": "ardupilot" if u % 2 else "px4"} for u in range(n_uavs)]
    extent = _district_side(n_buildings) / 2 * pitch + pitch
    return {
        "name": f"district-{n_buildings}-seed{seed}",
        "depot": {"position": {"lat": origin.lat, "lon": origin.lon, "alt": origin.alt, "alt_ref": "amsl"}},
        "bounds": {"min": [-extent, -extent, 0.0], "max": [extent, extent, 120.0]},
        "safety_margin": 4.0,
        "tasks": tasks,
        "fleet": fleet,
        "geojson": district_geojson(seed, n_buildings, origin, pitch),
        "objective": {"beta": 1.0},
        "planner": {"seed": seed},
    }
