"""Seeded, deterministic missions like the paper's experiments (section 4).

A 1000 x 1000 x 300 m city: a grid of blocks separated by corridors, each block holding a
building-like box, an extruded polygon, a vertical cylinder ('protected volume') or nothing (a
park). A ground depot in a corridor, N tasks in free space at varied heights with service times,
and M heterogeneous UAVs in 2 to 4 classes whose endurance budgets bind for the slower classes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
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


PRESETS: dict[str, Preset] = {
    # The demo weights makespan more, so its small fleet shares the work and shows several routes.
    "demo": Preset(n_tasks=8, n_uavs=3, blocks=4, beta=3.0),
    "paper-60-6": Preset(60, 6),
    "paper-120-12": Preset(120, 12),
    "paper-240-24": Preset(240, 24),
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
    obstacles = _city(rng, p.blocks)
    footprints = [_footprint(o) for o in obstacles]
    depot = _depot(obstacles, footprints, p.blocks)
    tasks = _tasks(rng, p.n_tasks, obstacles, footprints, depot)
    fleet = _fleet(rng, p.n_uavs, tasks, depot)
    return Mission(
        name=f"{preset}-seed{seed}",
        origin=origin,
        bounds=Bounds(min=(0.0, 0.0, 0.0), max=(SIZE, SIZE, HEIGHT)),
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


def _city(rng: np.random.Generator, blocks: int) -> list[Obstacle]:
    """One obstacle (or a park) per block of a ``blocks`` x ``blocks`` grid with corridors."""
    pitch = SIZE / blocks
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
    obstacles: list[Obstacle], footprints: list[Polygon | Point], blocks: int
) -> tuple[float, float, float]:
    pitch = SIZE / blocks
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
) -> list[Task]:
    tasks: list[Task] = []
    edge = 20.0
    while len(tasks) < n:
        x, y = rng.uniform(edge, SIZE - edge, 2)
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
    rng: np.random.Generator, m: int, tasks: list[Task], depot: tuple[float, float, float]
) -> list[UAV]:
    """M UAVs over 2-4 classes; budgets from a per-UAV workload estimate times the class slack."""
    n_classes = min(4, max(2, m // 3))
    classes = CLASSES[:n_classes]
    pos = np.array([t.position for t in tasks])
    service = sum(t.service_time for t in tasks)
    # Beardwood-Halton-Hammersley tour estimate, plus one depot round trip per UAV, plus detours.
    travel = (0.7124 * math.sqrt(len(tasks) * SIZE * SIZE) + m * 2 * 350.0) * 1.25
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
