"""The contract types: the mission JSON, the stage files (fleet instance, routes) and the plan.

Units everywhere: metres, seconds, m/s, m/s^2, 1/m. Positions are local ENU metres (x east, y north,
z up) relative to ``Mission.origin`` (``planner.geo`` defines the frame exactly). A mission may give
its positions in WGS84 instead; they are converted once, when the mission is read (``planner.geo``),
and the given form is kept in ``geo``. These models are the public contract of
``shared/design/ARCHITECTURE.md``: extend them, never rename a field.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_serializer, field_validator, model_validator

from planner.settings import PlannerSettings

Coord = Annotated[float, Field(ge=-1e7, le=1e7)]
"""A local coordinate in metres; 10,000 km either way is past any mission (and keeps arithmetic finite)."""
Vec2 = tuple[Coord, Coord]
Vec3 = tuple[Coord, Coord, Coord]
VertexIndex = Annotated[int, Field(ge=0, le=2**31 - 1)]


def _finite(values: tuple[float, ...] | list[float]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError("must be a finite number (NaN and infinity are not allowed)")


class _Strict(BaseModel):
    """Base for contract models: unknown fields are errors, so typos are reported, not ignored."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Origin(_Strict):
    """The geodetic anchor of the local frame: z = 0 is ``alt`` metres above mean sea level.

    Required, with no default: a mission never silently lands somewhere on Earth. A mission whose
    depot is geographic (with an AMSL altitude) may leave it out; the depot then is the origin.
    """

    lat: float = Field(ge=-90, le=90, description="Latitude of the local origin, degrees WGS84.")
    lon: float = Field(ge=-180, le=180, description="Longitude of the local origin, degrees WGS84.")
    alt: float = Field(ge=-500, le=9000, description="AMSL altitude of z = 0, metres (flat ground).")


AltitudeReference = Literal["amsl", "agl", "relative"]


class GeoPoint(_Strict):
    """A position as given in WGS84: degrees, and an altitude with what it is measured from."""

    lat: float = Field(ge=-90, le=90, description="Latitude, degrees WGS84.")
    lon: float = Field(ge=-180, le=180, description="Longitude, degrees WGS84.")
    alt: float = Field(ge=-1000, le=20000, description="Altitude, metres, measured from alt_ref.")
    alt_ref: AltitudeReference | None = Field(
        None, description="amsl (mean sea level), agl (the ground below), relative (the depot); "
        "default: the mission's altitude_reference."
    )


class TerrainGrid(_Strict):
    """A DEM sampled on the local frame: ``heights[j][i]`` is the ground (local z) at
    (x0 + i * spacing, y0 + j * spacing); filled by ``gcs`` when it reads the DEM file."""

    x0: float
    y0: float
    spacing: float = Field(gt=0, le=1000, description="Metres between grid nodes.")
    heights: list[list[float]] = Field(min_length=2, description="Rows south to north, columns west to east.")
    cell_max: list[list[float]] | None = Field(
        None, description="Per cell, an upper bound of the DEM's surface over it (default: its highest corner)."
    )

    @model_validator(mode="after")
    def _rectangular(self) -> TerrainGrid:
        widths = {len(r) for r in self.heights}
        if len(widths) != 1 or min(widths) < 2:
            raise ValueError("heights must be a rectangular grid of at least 2 x 2 nodes")
        for r in self.heights:
            _finite(r)
        if self.cell_max is not None:
            nx = min(widths)
            if len(self.cell_max) != len(self.heights) - 1 or any(len(r) != nx - 1 for r in self.cell_max):
                raise ValueError("cell_max must have one row fewer and one column fewer than heights")
            for r in self.cell_max:
                _finite(r)
        return self


class Terrain(_Strict):
    """The ground: flat at the origin's altitude (the default), or a DEM (GeoTIFF)."""

    kind: Literal["flat", "dem"] = Field("flat", description="flat: z = 0 is the ground; dem: a GeoTIFF.")
    path: str | None = Field(None, description="The DEM's GeoTIFF file (relative to the mission file).")
    step: float = Field(2.0, gt=0, le=50, description="Height of the ground's staircase layers, metres.")
    pad_radius: float | None = Field(
        None, gt=0, le=500, description="Take-off pad around the depot, metres (default: margin + 2)."
    )
    grid: TerrainGrid | None = Field(None, description="The DEM on the local frame (filled when the file is read).")
    upload_frame: Literal["default", "terrain"] = Field(
        "default", description="terrain: items above the DEM in ArduPilot's terrain frame (gcs.mavlink.altitude).")


class Bounds(_Strict):
    """The flight region Omega of eq. 1, an axis-aligned box in local metres."""

    min: Vec3 = Field(description="Lower corner [x, y, z], metres.")
    max: Vec3 = Field(description="Upper corner [x, y, z], metres; max z is the fleet-wide ceiling.")

    @model_validator(mode="after")
    def _ordered(self) -> Bounds:
        _finite(self.min + self.max)
        for axis, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if not hi > lo:
                raise ValueError(f"max[{axis}] must be greater than min[{axis}] ({hi} <= {lo})")
        return self


class Depot(_Strict):
    """The common depot (node 0): every UAV takes off and lands here."""

    position: Vec3 = Field(description="Depot position [x, y, z], metres; z is usually 0 (ground).")
    geo: GeoPoint | None = Field(None, description="The position as given in WGS84, when it was (kept).")


class Task(_Strict):
    """A task location visited by exactly one UAV, which holds there for ``service_time``."""

    id: str = Field(min_length=1, max_length=64, description="Unique task id, used in plans and reports.")
    position: Vec3 = Field(description="Task position [x, y, z], metres.")
    service_time: float = Field(0.0, ge=0, le=86400, description="Hold time at the task, seconds.")
    geo: GeoPoint | None = Field(None, description="The position as given in WGS84, when it was (kept).")


class BoxObstacle(_Strict):
    """An axis-aligned box."""

    kind: Literal["box"] = "box"
    id: str | None = Field(None, description="Optional name used in reports (default: obstacles[k]).")
    min: Vec3 = Field(description="Lower corner [x, y, z], metres.")
    max: Vec3 = Field(description="Upper corner [x, y, z], metres.")

    @model_validator(mode="after")
    def _ordered(self) -> BoxObstacle:
        for axis, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if not hi > lo:
                raise ValueError(f"max[{axis}] must be greater than min[{axis}] ({hi} <= {lo})")
        return self


class _Extruded(_Strict):
    """An obstacle with a vertical extent (its subclasses define ``z_min`` and ``z_max``)."""

    @model_validator(mode="after")
    def _vertical(self) -> Self:
        z_min, z_max = self.__dict__["z_min"], self.__dict__["z_max"]
        if not z_max > z_min:
            raise ValueError(f"z_max must be greater than z_min ({z_max} <= {z_min})")
        return self


class PrismObstacle(_Extruded):
    """A vertical extrusion of a simple polygon (convex or not, either orientation)."""

    kind: Literal["prism"] = "prism"
    id: str | None = Field(None, description="Optional name used in reports (default: obstacles[k]).")
    polygon: list[Vec2] = Field(min_length=3, description="Footprint vertices [[x, y], ...], metres.")
    z_min: float = Field(0.0, description="Bottom of the extrusion, metres.")
    z_max: float = Field(description="Top of the extrusion, metres.")


class CylinderObstacle(_Extruded):
    """A vertical cylinder (a tower or a protected volume), ground-based or elevated."""

    kind: Literal["cylinder"] = "cylinder"
    id: str | None = Field(None, description="Optional name used in reports (default: obstacles[k]).")
    center: Vec2 = Field(description="Axis position [x, y], metres.")
    radius: float = Field(gt=0, description="Radius, metres.")
    z_min: float = Field(0.0, description="Bottom, metres.")
    z_max: float = Field(description="Top, metres.")


class MeshObstacle(_Strict):
    """A closed triangle mesh (watertight, consistently oriented)."""

    kind: Literal["mesh"] = "mesh"
    id: str | None = Field(None, description="Optional name used in reports (default: obstacles[k]).")
    vertices: list[Vec3] = Field(min_length=4, description="Vertex positions [[x, y, z], ...], metres.")
    faces: list[tuple[VertexIndex, VertexIndex, VertexIndex]] = Field(
        min_length=4, description="Triangles as vertex indices."
    )


Obstacle = Annotated[
    BoxObstacle | PrismObstacle | CylinderObstacle | MeshObstacle, Field(discriminator="kind")
]


class UAV(_Strict):
    """One vehicle of the fleet and its limits (v_max, a_max, kappa_max, B_u of section 3.1)."""

    id: str = Field(min_length=1, max_length=64, description="Unique UAV id.")
    max_speed: float = Field(gt=0, le=100, description="Maximum horizontal speed, m/s.")
    max_accel: float = Field(gt=0, le=50, description="Maximum acceleration (tangential and lateral), m/s^2.")
    max_climb_rate: float = Field(gt=0, le=50, description="Maximum climb rate, m/s.")
    max_descent_rate: float = Field(gt=0, le=50, description="Maximum descent rate, m/s.")
    max_curvature: float = Field(gt=0, le=10, description="Maximum path curvature, 1/m.")
    endurance: float = Field(gt=0, le=86400, description="Endurance budget B_u: flight + service, seconds.")
    ceiling: float | None = Field(
        None, description="Highest altitude the UAV may fly, metres (default: bounds.max z)."
    )
    autopilot: Literal["px4", "ardupilot"] = Field("px4", description="Autopilot personality for uploads.")


class Objective(_Strict):
    """Weights of the fleet objective F = sum C_u + beta max C_u (eq. 6)."""

    beta: float = Field(0.6, ge=0, le=1000, description="Weight of the makespan term, dimensionless.")


class Mission(_Strict):
    """A complete mission: what an operator sends to plan."""

    name: str = Field("mission", max_length=200, description="Free-form mission name.")
    origin: Origin = Field(
        description="Geodetic anchor of the local frame (required; derived from a geographic AMSL depot)."
    )
    altitude_reference: AltitudeReference | None = Field(
        None, description="Default alt_ref of the geographic positions that do not state their own."
    )
    geojson: dict[str, Any] | None = Field(
        None, description="A GeoJSON FeatureCollection of footprints and no-fly zones; turned into obstacles "
        "when the mission is read (then null). See docs/mission-format.md."
    )
    geojson_settings: dict[str, Any] | None = Field(
        None, description="How the GeoJSON block is read (storey_height, default_height, ...)."
    )
    terrain: Terrain | None = Field(None, description="The ground model (default: flat at origin.alt).")
    bounds: Bounds
    safety_margin: float = Field(5.0, ge=0, le=100, description="Minimum obstacle clearance, metres.")
    depot: Depot
    tasks: list[Task] = Field(description="Tasks to visit (N >= 1).")
    obstacles: list[Obstacle] = Field(default_factory=list, description="Static obstacles.")
    fleet: list[UAV] = Field(description="The heterogeneous fleet (M >= 1).")
    objective: Objective = Field(default_factory=Objective)
    planner: PlannerSettings = Field(
        default_factory=PlannerSettings, description="Overrides of the planner's settings."
    )

    @model_validator(mode="before")
    @classmethod
    def _resolve_geographic(cls, data: Any) -> Any:
        """Geographic positions and GeoJSON become local metres here, once (``planner.geo``)."""
        if not isinstance(data, dict):
            return data
        from pydantic_core import PydanticCustomError

        from planner.geo import has_geographic, resolve

        if not has_geographic(data):
            return data  # a missing origin is then pydantic's own ``missing`` at ``origin``
        resolved, issues = resolve(data)
        errors = [i for i in issues if i.severity == "error"]
        if errors:
            text = "; ".join(f"{i.path}: {i.message} [{i.kind}]" for i in errors)
            raise PydanticCustomError("geographic", "{text}", {"text": text})
        return resolved

    def ceiling_of(self, uav: UAV) -> float:
        """The altitude limit a UAV plans under: its own ceiling, capped by the region."""
        top = self.bounds.max[2]
        return top if uav.ceiling is None else min(uav.ceiling, top)

    def node_ids(self) -> list[str]:
        """Node ids in matrix order: ``depot`` is node 0, then tasks in mission order."""
        return ["depot", *(t.id for t in self.tasks)]

    def node_positions(self) -> list[Vec3]:
        return [self.depot.position, *(t.position for t in self.tasks)]


# ----------------------------------------------------------------------------------------------
# Stage files


class FleetInstance(_Strict):
    """What stage 1 hands stage 2: per-UAV directed travel-time matrices (eq. 9), node 0 the depot."""

    n_tasks: int = Field(ge=0)
    n_uavs: int = Field(ge=1)
    beta: float = Field(0.6, ge=0)
    service_time: list[float] = Field(description="[N+1] seconds, 0 at the depot.")
    budget: list[float] = Field(description="[M] endurance budgets, seconds.")
    cost: list[list[list[float | None]]] = Field(
        description="[M][N+1][N+1] travel times, seconds; null marks a forbidden transition."
    )
    nodes: list[str] | None = None
    uavs: list[str] | None = None
    positions: list[Vec3] | None = Field(None, description="[N+1] node coordinates, metres.")
    reasons: dict[str, str] | None = Field(
        None, description="Why a transition is forbidden, keyed 'p->q' by node id (extension)."
    )

    @field_serializer("cost")
    def _cost_out(self, cost: Any) -> list[list[list[float | None]]]:
        """Stage 1 builds ``cost`` shared per kind of UAV (planner.paths.travel); JSON gets the full list."""
        to_nested = getattr(cost, "to_nested", None)
        return to_nested() if callable(to_nested) else cost  # type: ignore[no-any-return]

    @model_validator(mode="after")
    def _shapes(self) -> FleetInstance:
        n1, m = self.n_tasks + 1, self.n_uavs
        if len(self.service_time) != n1:
            raise ValueError(f"service_time has {len(self.service_time)} entries, expected n_tasks+1 = {n1}")
        if len(self.budget) != m:
            raise ValueError(f"budget has {len(self.budget)} entries, expected n_uavs = {m}")
        if len(self.cost) != m:
            raise ValueError(f"cost has {len(self.cost)} matrices, expected n_uavs = {m}")
        for u, mat in enumerate(self.cost):
            if len(mat) != n1 or any(len(row) != n1 for row in mat):
                raise ValueError(f"cost[{u}] must be {n1} x {n1}")
        for name, opt in (("nodes", self.nodes), ("positions", self.positions)):
            if opt is not None and len(opt) != n1:
                raise ValueError(f"{name} has {len(opt)} entries, expected n_tasks+1 = {n1}")
        if self.uavs is not None and len(self.uavs) != m:
            raise ValueError(f"uavs has {len(self.uavs)} entries, expected n_uavs = {m}")
        return self


class PathRecord(_Strict):
    """One stored raw path of the paths file: a certified polyline between two nodes."""

    geometry_class: str
    from_: str = Field(alias="from")
    to: str
    waypoints: list[Vec3]
    length: float

    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class PathsFile(_Strict):
    paths: list[PathRecord]


class ObjectiveValue(_Strict):
    """The fleet objective of a solution: F of eq. 6 and its parts."""

    F: float
    makespan: float
    total_cost: float
    imbalance_cv: float


class Unassigned(_Strict):
    """A task that is not in any route, and why (nothing is dropped silently)."""

    task: int | str = Field(description="Node index (routes file) or task id (plan).")
    reason: str


class Routes(_Strict):
    """What stage 2 returns: one depot-to-depot route per UAV in fleet order."""

    routes: list[list[int]]
    objective: ObjectiveValue
    unassigned: list[Unassigned] = Field(default_factory=list)
    method: str | None = None
    runtime_s: float | None = None


# ----------------------------------------------------------------------------------------------
# The plan


class Spline(_Strict):
    """A cubic B-spline r(xi), 0 <= xi <= 1 (eq. 23): knot vector, control points d_j, degree."""

    degree: int = 3
    knots: list[float]
    control_points: list[Vec3]


NO_OBSTACLE_CLEARANCE = 1e6
"""Metres reported as a leg's clearance when no obstacle exists to measure it against."""


class Leg(_Strict):
    """One flown node-to-node segment of a route."""

    from_: str = Field(alias="from")
    to: str
    raw_path: list[Vec3]
    spline: Spline | None = Field(None, description="None where the leg is flown as the raw polyline.")
    length: float = Field(description="Length of the flown (smoothed) geometry, metres.")
    planned_time: float = Field(description="Matrix travel time c_u(p, q), seconds.")
    duration: float = Field(description="Time-scaled flight time of the smoothed leg, seconds.")
    max_curvature: float = Field(description="Max curvature of the flown geometry by eq. 25, 1/m.")
    min_clearance: float = Field(description="Minimum obstacle clearance of the flown geometry, metres "
                                 f"({NO_OBSTACLE_CLEARANCE:g} where the world has no obstacle: JSON has no infinity).")
    fallback: str | None = Field(None, description="Why the leg fell back to a safer shape, if it did.")
    hold: float = Field(0.0, ge=0, description="Hover at the leg's end before the next leg, seconds: the task's "
                        "service time plus any deconfliction hold (0 back at the depot).")

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    @field_validator("min_clearance", mode="before")
    @classmethod
    def _no_obstacle(cls, value: object) -> object:
        """An empty world's clearance is unbounded: reported as NO_OBSTACLE_CLEARANCE."""
        if isinstance(value, (int, float)) and value == math.inf:
            return NO_OBSTACLE_CLEARANCE
        return value


class Trajectory(_Strict):
    """A time-sampled trajectory from take-off to landing; t is seconds since mission start."""

    t: list[float]
    position: list[Vec3]
    velocity: list[Vec3]
    acceleration: list[Vec3] | None = None


class UavPlan(_Strict):
    uav: str
    tasks: list[str] = Field(description="Ordered task ids visited.")
    route_cost: float = Field(description="C_u of eq. 4 on the matrix, seconds.")
    realised_duration: float = Field(0.0, description="Flight + service after smoothing, seconds.")
    departure_delay: float = Field(0.0, description="Hold on the ground before take-off, seconds.")
    over_budget: bool = False
    legs: list[Leg] = Field(default_factory=list)
    trajectory: Trajectory | None = None


class PlanNode(_Strict):
    """A node of the plan in both forms: local metres and WGS84 (alt AMSL)."""

    id: str
    position: Vec3 = Field(description="Local [x, y, z], metres.")
    lat: float
    lon: float
    alt: float = Field(description="Altitude, metres AMSL.")
    geo: GeoPoint | None = Field(None, description="The position as the mission gave it, when geographic.")


class Plan(_Strict):
    """The whole result of ``plan_mission``."""

    mission: str
    origin: Origin | None = Field(None, description="The mission's origin: the local frame of every position.")
    nodes: list[PlanNode] = Field(default_factory=list, description="Depot and tasks, local and WGS84.")
    objective: ObjectiveValue
    uavs: list[UavPlan]
    unassigned: list[Unassigned] = Field(default_factory=list)
    timings: dict[str, float] = Field(default_factory=dict, description="Seconds per stage.")
    min_separation: float | None = Field(None, description="Closest approach between UAVs, metres.")
    warnings: list[str] = Field(default_factory=list)

    @field_validator("uavs")
    @classmethod
    def _unique(cls, v: list[UavPlan]) -> list[UavPlan]:
        ids = [p.uav for p in v]
        if len(set(ids)) != len(ids):
            raise ValueError("UAV ids must be unique")
        return v
