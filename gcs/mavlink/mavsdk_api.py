"""The part of MAVSDK-Python 4.x that the MAVSDK backend calls, typed.

MAVSDK-Python ships no type hints (mypy sees every name it exports as untyped). These protocols are the
adapter's side of the seam: the backend holds MAVSDK's objects under these types, so everything it
does with them is checked, and a MAVSDK upgrade that renames a call fails here, in one place.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol


class Named(Protocol):
    """A MAVSDK enum value (``ConnectionResult``, ``MissionRawResult.Result``, a log level)."""

    @property
    def name(self) -> str: ...


class RawMissionItem(Protocol):
    """``mavsdk.plugins.mission_raw.MissionItem``: the fields of MISSION_ITEM_INT."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int


class MissionRawPlugin(Protocol):
    """``mavsdk.plugins.mission_raw.MissionRaw`` (blocking calls; a failure raises ``MissionRawError``)."""

    def upload_mission(self, mission_items: Sequence[RawMissionItem]) -> None: ...
    def upload_geofence(self, mission_items: Sequence[RawMissionItem]) -> None: ...
    def upload_rally_points(self, mission_items: Sequence[RawMissionItem]) -> None: ...
    def download_mission(self) -> Sequence[RawMissionItem]: ...
    def download_geofence(self) -> Sequence[RawMissionItem]: ...
    def download_rallypoints(self) -> Sequence[RawMissionItem]: ...


class ParamPlugin(Protocol):
    """``mavsdk.plugins.param.Param`` (a failure raises ``ParamError``)."""

    def get_param_float(self, name: str) -> float: ...
    def get_param_int(self, name: str) -> int: ...
    def set_param_float(self, name: str, value: float) -> None: ...
    def set_param_int(self, name: str, value: int) -> None: ...
    def destroy(self) -> None: ...


class Position(Protocol):
    """``mavsdk.plugins.telemetry.Position`` (NaN where the vehicle has not sent it)."""

    latitude_deg: float
    longitude_deg: float
    absolute_altitude_m: float


class TelemetryPlugin(Protocol):
    """``mavsdk.plugins.telemetry.Telemetry``."""

    def home(self) -> Position: ...
    def destroy(self) -> None: ...


class System(Protocol):
    """``mavsdk.System``: one vehicle MAVSDK has heard."""

    def get_system_id(self) -> int: ...
    def is_connected(self) -> bool: ...


class Instance(Protocol):
    """``mavsdk.Mavsdk``: one MAVSDK instance with its connections."""

    def add_any_connection(self, connection_url: str) -> Named: ...
    def get_systems(self) -> Sequence[System]: ...
    def destroy(self) -> None: ...
