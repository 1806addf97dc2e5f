"""The MAVLink side of the product: plans to verified missions (or streamed setpoints) on a fleet.

The public API is re-exported here (``__all__``; tests/gcs/test_public_api.py guards it):
``upload_fleet`` (verified uploads), ``build_mission`` / ``build_fence`` (the items), ``export_plan``
(files), ``fly_trajectories`` / ``start_fleet_missions`` (flying), ``open_transport`` (links). See
docs/mavlink.md. Names load on first use, so importing one light module (``gcs.mavlink.states``) does
not load pymavlink, MAVSDK or the obstacle world.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gcs.mavlink.builder import (
        BuildOptions,
        BuiltMission,
        LegTiming,
        MissionBuildError,
        MissionTooLarge,
        build_mission,
    )
    from gcs.mavlink.export import export_plan
    from gcs.mavlink.fence import FenceDecision, FenceOptions, FencePlan, build_fence
    from gcs.mavlink.fly import TrajectoryOptions, TrajectoryResult, fly_trajectories, start_fleet_missions
    from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
    from gcs.mavlink.items import Autopilot, MissionItem, MissionType, compare_plans
    from gcs.mavlink.protocol import FailureKind, LinkTiming, MissionClient, MissionProtocolError
    from gcs.mavlink.states import PartResult, PartState, UploadState, VehicleActivity
    from gcs.mavlink.transport import Transport, TransportError, open_transport, parse_url
    from gcs.mavlink.upload import (
        UploadOptions,
        UploadResult,
        VehicleLink,
        VehiclePlans,
        VehicleProgress,
        plans_for,
        upload_fleet,
        upload_vehicle,
        upload_world,
    )

_HOMES: dict[str, tuple[str, ...]] = {
    "builder": ("BuildOptions", "BuiltMission", "LegTiming", "MissionBuildError", "MissionTooLarge", "build_mission"),
    "export": ("export_plan",),
    "fence": ("FenceDecision", "FenceOptions", "FencePlan", "build_fence"),
    "fly": ("TrajectoryOptions", "TrajectoryResult", "fly_trajectories", "start_fleet_missions"),
    "geodesy": ("AltitudeFrame", "LocalFrame"),
    "items": ("Autopilot", "MissionItem", "MissionType", "compare_plans"),
    "protocol": ("FailureKind", "LinkTiming", "MissionClient", "MissionProtocolError"),
    "states": ("PartResult", "PartState", "UploadState", "VehicleActivity"),
    "transport": ("Transport", "TransportError", "open_transport", "parse_url"),
    "upload": ("UploadOptions", "UploadResult", "VehicleLink", "VehiclePlans", "VehicleProgress", "plans_for",
               "upload_fleet", "upload_vehicle", "upload_world"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = [
    "AltitudeFrame", "Autopilot", "BuildOptions", "BuiltMission", "FailureKind", "FenceDecision", "FenceOptions",
    "FencePlan", "LegTiming", "LinkTiming", "LocalFrame", "MissionBuildError", "MissionClient", "MissionItem",
    "MissionProtocolError", "MissionTooLarge", "MissionType", "PartResult", "PartState", "TrajectoryOptions",
    "TrajectoryResult", "Transport", "TransportError", "UploadOptions", "UploadResult", "UploadState",
    "VehicleActivity", "VehicleLink", "VehiclePlans", "VehicleProgress", "build_fence", "build_mission",
    "compare_plans", "export_plan", "fly_trajectories", "open_transport", "parse_url", "plans_for",
    "start_fleet_missions", "upload_fleet", "upload_vehicle", "upload_world",
]


def __getattr__(name: str) -> object:
    """Load a public name from the module that defines it (PEP 562), once."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'gcs.mavlink' has no attribute {name!r}")
    value = getattr(import_module(f"gcs.mavlink.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
