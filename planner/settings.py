"""Planner settings: every tunable parameter of every stage, with its default.

The defaults live here (and are mirrored, with comments, in ``configs/planner.toml``); a mission's
``planner`` block overrides any of them. Where the paper gives a value it is used and noted.
Every model is frozen: ``merged`` (once per plan, in ``plan_mission``) and ``updated`` make new ones.
The stage-2 and stage-3 method names are the registries' (``planner.fleet.routing_method_names``,
``planner.smoothing.smoothing_method_names``): validated against them and listed in the JSON schema.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _routing_names() -> tuple[str, ...]:
    from planner.fleet.methods import routing_method_names  # the registry imports these settings

    return routing_method_names()


def _smoothing_names() -> tuple[str, ...]:
    from planner.smoothing.methods import smoothing_method_names  # the registry imports these settings

    return smoothing_method_names()


def _registered(
    names: Callable[[], tuple[str, ...]],
) -> tuple[Callable[[str], str], Callable[[dict[str, Any]], None]]:
    """The check of a method name against a registry, and the JSON schema hook listing its names."""

    def check(value: str) -> str:
        if value not in names():
            raise ValueError(f"unknown method {value!r}; choose one of {', '.join(names())}")
        return value

    def schema(js: dict[str, Any]) -> None:
        js["enum"] = list(names())

    return check, schema


_check_routing, _routing_schema = _registered(_routing_names)
_check_smoothing, _smoothing_schema = _registered(_smoothing_names)
RoutingMethodName = Annotated[str, AfterValidator(_check_routing), Field(json_schema_extra=_routing_schema)]
SmoothingMethodName = Annotated[str, AfterValidator(_check_smoothing), Field(json_schema_extra=_smoothing_schema)]


class CostWeights(_Section):
    """alpha_L .. alpha_H of eq. 8 (see docs/stage1-cost.md for each term's formula)."""

    length: float = Field(1.0, ge=0, description="alpha_L, weight of path length L.")
    smoothness: float = Field(20.0, ge=0, description="alpha_S, weight of turn / climb changes S.")
    risk: float = Field(50.0, ge=0, description="alpha_R, weight of near-obstacle exposure R.")
    energy: float = Field(0.5, ge=0, description="alpha_E, weight of climb effort E.")
    altitude: float = Field(0.05, ge=0, description="alpha_H, weight of altitude regularisation H.")


class PathSettings(_Section):
    """Stage 1: pairwise path planning (section 3.2)."""

    engine: Literal["roadmap", "paper"] = Field(
        "roadmap",
        description="'roadmap' seeds the metaheuristic from a visibility roadmap; "
        "'paper' is the paper's random initialisation.",
    )
    algorithm: Literal["de_ewoa", "de", "woa", "pso", "sos", "gwo"] = "de_ewoa"
    population: int = Field(50, ge=4, le=1000, description="Population size (paper: 50).")
    iterations: int = Field(50, ge=1, le=10000, description="Iterations (paper: 50).")
    waypoints: int = Field(5, ge=1, le=30, description="Intermediate waypoints per candidate path.")
    de_fraction: float = Field(0.2, gt=0, lt=1, description="Share of iterations spent in the DE phase.")
    de_scale: float = Field(0.8, gt=0, le=2, description="DE scaling factor F of eq. 10.")
    de_crossover: float = Field(0.9, ge=0, le=1, description="DE binomial crossover rate.")
    risk_distance: float = Field(10.0, ge=0, description="Clearance beyond the margin that costs risk, m.")
    extra_clearance: float = Field(
        1.0, ge=0, description="Clearance kept above the margin so smoothing has room, metres."
    )
    weights: CostWeights = Field(default_factory=CostWeights)
    roadmap_altitudes: int = Field(3, ge=1, le=10, description="Altitude layers of the roadmap.")
    workers: int = Field(0, ge=0, le=256, description="Process-pool size (0: one per core).")
    granular_neighbours: int | None = Field(
        None,
        ge=1,
        description="Plan paths only between each task and its k nearest tasks (and the depot and every "
        "task); other pairs are forbidden. None: all pairs below 300 tasks, 40 nearest from there "
        "(docs/scale.md).",
    )


class FleetSettings(_Section):
    """Stage 2: task distribution and routing (section 3.3)."""

    method: RoutingMethodName = "default"
    lambda_: float = Field(0.5, gt=0, alias="lambda", description="lambda of eq. 13.")
    eta0: float = Field(0.5, gt=0, description="Initial offset step eta_0 of eq. 18.")
    gamma: float = Field(0.1, ge=0, description="Step damping gamma of eq. 18.")
    partition_iterations: int = Field(100, ge=1, le=100000, description="Cap on eq. 16-19 rounds.")
    imbalance_tolerance: float = Field(0.02, ge=0, description="Stop when CV of loads falls below.")
    time_limit: float | None = Field(
        None, gt=0, description="Seconds for 'default' (None: ~1 s per 60 tasks, see docs)."
    )

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True, frozen=True)


class SmoothingSettings(_Section):
    """Stage 3: B-spline smoothing and time scaling (section 3.4)."""

    method: SmoothingMethodName = "adaptive"
    fit_weight: float = Field(1.0, ge=0, description="eta_1 of eq. 24 (fit).")
    curvature_weight: float = Field(50.0, ge=0, description="eta_2 of eq. 24 (curvature).")
    length_weight: float = Field(0.5, ge=0, description="eta_3 of eq. 24 (length).")
    clearance_weight: float = Field(100.0, ge=0, description="eta_4 of eq. 24 (clearance).")
    clearance_buffer: float = Field(
        1.5, ge=0, le=20, description="Metres above the safety margin that eq. 24's clearance term asks for where "
        "the corridor allows: room for the autopilot's tracking error (docs/stage3-smoothing.md).")
    sample_dt: float = Field(0.1, gt=0, le=1, description="Trajectory sampling period, seconds.")
    min_separation: float = Field(15.0, ge=0, description="Minimum UAV-UAV separation, metres.")


class PlannerSettings(_Section):
    """All planner settings. Every field has a default; a mission may override any subset."""

    seed: int = Field(1, ge=0, description="Seed of every random choice: same seed, same plan.")
    paths: PathSettings = Field(default_factory=PathSettings)
    fleet: FleetSettings = Field(default_factory=FleetSettings)
    smoothing: SmoothingSettings = Field(default_factory=SmoothingSettings)

    def updated(self, patch: Mapping[str, Any]) -> PlannerSettings:
        """New settings with the nested ``patch`` applied (e.g. ``{"paths": {"workers": 1}}``), validated."""
        data = self.model_dump(by_alias=True)
        _deep_update(data, dict(patch))
        return PlannerSettings.model_validate(data)


def merged(base: PlannerSettings, overrides: PlannerSettings) -> PlannerSettings:
    """``base`` with every field that ``overrides`` sets explicitly (a mission's planner block) applied."""
    return base.updated(overrides.model_dump(exclude_unset=True, by_alias=True))


def _deep_update(into: dict[str, Any], patch: dict[str, Any]) -> None:
    for key, value in patch.items():
        current = into.get(key)
        if isinstance(value, dict) and isinstance(current, dict):
            _deep_update(current, value)
        else:
            into[key] = value
