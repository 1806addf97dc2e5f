"""The same uploads through MAVSDK 4.x (the ctypes binding: MissionRaw for mission / geofence / rally).

A small typed adapter: our ``MissionItem`` values in and out, MAVSDK's result codes mapped onto our
``FailureKind`` with a sentence, one ``Mavsdk`` instance per vehicle (its own connection), the
vehicle picked by system id. MAVSDK runs its own transfer state machine (its timeouts and retries);
verification still downloads and compares here, with the same rules as the pymavlink backend.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import replace
from typing import TYPE_CHECKING

from gcs.mavlink.items import MissionItem, MissionType
from gcs.mavlink.mavsdk_api import (
    Instance,
    MissionRawPlugin,
    Named,
    ParamPlugin,
    RawMissionItem,
    System,
    TelemetryPlugin,
)
from gcs.mavlink.protocol import (
    MISSION_RESULT_TEXT,
    PARAM_TYPE_REAL32,
    FailureKind,
    MissionProtocolError,
    Progress,
    float32,
)
from gcs.mavlink.transport import parse_url

if TYPE_CHECKING:
    from gcs.mavlink.upload import VehicleLink

Table = dict[str, tuple[FailureKind, str]]


def _as(kind: FailureKind, **sentences: str) -> Table:
    """MAVSDK result names that all mean ``kind``, each with its sentence."""
    return {name: (kind, text) for name, text in sentences.items()}


# MissionRawResult names that are MAV_MISSION_RESULTs: the pymavlink path's sentences (protocol.py)
_MISSION_RESULTS: dict[str, tuple[FailureKind, int]] = {
    "ERROR": (FailureKind.NACK, 1), "TOO_MANY_MISSION_ITEMS": (FailureKind.TOO_LARGE, 4),
    "UNSUPPORTED": (FailureKind.NACK, 3), "INVALID_ARGUMENT": (FailureKind.NACK, 5),
    "INVALID_SEQUENCE": (FailureKind.NACK, 13), "DENIED": (FailureKind.NACK, 14),
    "TRANSFER_CANCELLED": (FailureKind.CANCELLED, 15),
}
# the link's results, shared by the MissionRaw and Param plugins
_LINK_RESULTS: Table = {
    "TIMEOUT": (FailureKind.TIMEOUT, "the vehicle stopped answering"),
    **_as(FailureKind.LINK, NO_SYSTEM="no vehicle connected", CONNECTION_ERROR="the connection failed"),
}
# MissionRawResult name -> (kind, sentence)
_RESULTS: Table = {
    **{name: (kind, MISSION_RESULT_TEXT[code]) for name, (kind, code) in _MISSION_RESULTS.items()},
    **_LINK_RESULTS,
    **_as(FailureKind.NACK, BUSY="the vehicle is busy with another transfer",
          NO_MISSION_AVAILABLE="the vehicle has no plan of this type",
          MISSION_TYPE_NOT_CONSISTENT="items of mixed mission types", PROTOCOL_ERROR="mission protocol error",
          INT_MESSAGES_NOT_SUPPORTED="the vehicle does not support MISSION_ITEM_INT"),
}
# ParamResult name -> (kind, sentence)
_PARAM_RESULTS: Table = {
    **_LINK_RESULTS,
    "TIMEOUT": (FailureKind.TIMEOUT, "the vehicle did not confirm the value (no PARAM_VALUE with it)"),
    **_as(FailureKind.REFUSED, DOES_NOT_EXIST="the vehicle has no such parameter",
          VALUE_OUT_OF_RANGE="the value is out of the parameter's range",
          PERMISSION_DENIED="the vehicle denied the change", READ_ONLY="the parameter is read-only",
          WRONG_TYPE="the parameter has another type", TYPE_MISMATCH="the parameter has another type"),
}

_log = logging.getLogger("mavsdk")
_routed = False


def route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging (logger 'mavsdk') instead of stdout."""
    global _routed
    if _routed:
        return
    from mavsdk.logging import log_subscribe

    levels = {"DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARN": logging.WARNING, "ERROR": logging.ERROR}

    def handler(level: Named, message: str, file: str | None, line: int) -> bool:
        _log.log(levels.get(level.name, logging.INFO), "%s", message)
        return True

    log_subscribe(handler)
    _routed = True


def to_mavsdk(item: MissionItem) -> RawMissionItem:
    from mavsdk.plugins.mission_raw.mission_raw import MissionItem as RawItem

    made: RawMissionItem = RawItem(item.seq, item.frame, item.command, item.current, item.autocontinue, item.param1,
                                   item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type)
    return made


def from_mavsdk(raw: RawMissionItem) -> MissionItem:
    return MissionItem(seq=int(raw.seq), frame=int(raw.frame), command=int(raw.command), current=int(raw.current),
                       autocontinue=int(raw.autocontinue), param1=float(raw.param1), param2=float(raw.param2),
                       param3=float(raw.param3), param4=float(raw.param4), x=int(raw.x), y=int(raw.y),
                       z=float(raw.z), mission_type=int(raw.mission_type))


def _error(exc: Exception, what: str) -> MissionProtocolError:
    result = getattr(exc, "result", None)
    name = getattr(result, "name", str(result))
    kind, text = _RESULTS.get(name, (FailureKind.NACK, f"MAVSDK result {name}"))
    return MissionProtocolError(kind, f"{what} failed: {text} (MAVSDK {name})")


def _param_error(exc: Exception, what: str) -> MissionProtocolError:
    name = getattr(getattr(exc, "result", None), "name", str(exc))
    kind, text = _PARAM_RESULTS.get(name, (FailureKind.REFUSED, f"MAVSDK result {name}"))
    return MissionProtocolError(kind, f"{what} failed: {text} (MAVSDK {name})")


class MavsdkBackend:
    """One vehicle through MAVSDK's MissionRaw plugin (the GCS role)."""

    def __init__(self, link: VehicleLink, cancel: threading.Event) -> None:
        if link.signing_key is not None:
            raise ValueError("MAVLink signing is not available through the MAVSDK backend; use pymavlink")
        parse_url(link.url)
        self.link = link
        self.cancel = cancel
        self._mavsdk: Instance | None = None
        self._raw: MissionRawPlugin | None = None
        self._system: System | None = None
        self._param: ParamPlugin | None = None
        self._telemetry: TelemetryPlugin | None = None
        self.home_timeout = 3.0  # seconds to wait for the vehicle's HOME_POSITION (MAVSDK asks for it itself)
        self.boot_grace = 6.0  # seconds after connecting in which NO_SPACE means "still booting"
        self._boot_grace_until = 0.0

    def connect(self, timeout: float) -> None:
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        from mavsdk.plugins.mission_raw import MissionRaw

        route_mavsdk_logs()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        url = self.link.url.replace("tcpout://", "tcp://") if self.link.url.startswith("tcpout") else self.link.url
        result = self._mavsdk.add_any_connection(url)
        if result != ConnectionResult.SUCCESS:
            raise MissionProtocolError(FailureKind.LINK, f"MAVSDK cannot open {self.link.url}: {result.name}")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.cancel.is_set():
                raise MissionProtocolError(FailureKind.CANCELLED, "cancelled by the operator")
            for system in self._mavsdk.get_systems():
                if system.get_system_id() == self.link.system_id and system.is_connected():
                    self._raw = MissionRaw(system)
                    self._system = system
                    self._boot_grace_until = time.monotonic() + self.boot_grace
                    return
            time.sleep(0.05)
        raise MissionProtocolError(FailureKind.LINK,
                                   f"MAVSDK saw no vehicle with system id {self.link.system_id} in {timeout:g} s")

    def upload(self, items: list[MissionItem], mission_type: int, progress: Progress | None) -> None:
        from mavsdk.plugins.mission_raw.mission_raw import MissionRawError

        # MAVSDK insists on exactly one current item (CURRENT_INVALID otherwise): the first
        raw = [to_mavsdk(replace(it, seq=k, current=int(k == 0))) for k, it in enumerate(items)]
        plugin = self._mission_raw()
        call = {MissionType.MISSION: plugin.upload_mission, MissionType.FENCE: plugin.upload_geofence,
                MissionType.RALLY: plugin.upload_rally_points}[MissionType(mission_type)]
        if progress:
            progress(0, len(items))
        while True:
            try:
                call(raw)
                break
            except MissionRawError as exc:
                err = _error(exc, f"{MissionType(mission_type).name.lower()} upload")
                # ArduCopter answers NO_SPACE until it has booted (facts sheet section 7): retry a while
                if err.kind is FailureKind.TOO_LARGE and time.monotonic() < self._boot_grace_until:
                    time.sleep(0.5)
                    continue
                raise err from exc
        if progress:
            progress(len(items), len(items))

    def download(self, mission_type: int, progress: Progress | None) -> list[MissionItem]:
        from mavsdk.plugins.mission_raw.mission_raw import MissionRawError

        plugin = self._mission_raw()
        call = {MissionType.MISSION: plugin.download_mission, MissionType.FENCE: plugin.download_geofence,
                MissionType.RALLY: plugin.download_rallypoints}[MissionType(mission_type)]
        try:
            got = [from_mavsdk(r) for r in call()]
        except MissionRawError as exc:
            if getattr(getattr(exc, "result", None), "name", "") == "NO_MISSION_AVAILABLE":
                return []
            raise _error(exc, f"{MissionType(mission_type).name.lower()} download") from exc
        if progress:
            progress(len(got), len(got))
        return got

    def plan_id(self, mission_type: int) -> int | None:
        """MAVSDK's MissionRaw does not expose plan ids."""
        return None

    def _vehicle(self) -> System:
        if self._system is None:
            raise MissionProtocolError(FailureKind.LINK, "not connected (connect() first)")
        return self._system

    def _mission_raw(self) -> MissionRawPlugin:
        if self._raw is None:
            raise MissionProtocolError(FailureKind.LINK, "not connected (connect() first)")
        return self._raw

    def _params(self) -> ParamPlugin:
        if self._param is None:
            from mavsdk.plugins.param import Param

            self._param = Param(self._vehicle())
        return self._param

    def get_param(self, name: str, param_type: int) -> float:
        """MAVSDK's Param plugin (get_param_float / get_param_int: it knows each stack's integer encoding)."""
        from mavsdk.plugins.param.param import ParamError

        param = self._params()
        try:
            if param_type == PARAM_TYPE_REAL32:
                return float32(float(param.get_param_float(name)))
            return float(param.get_param_int(name))
        except ParamError as exc:
            raise _param_error(exc, f"reading {name}") from exc

    def set_param(self, name: str, value: float, param_type: int) -> float:
        """Set through MAVSDK, then read back and compare (float32), so a vehicle that kept another value fails."""
        from mavsdk.plugins.param.param import ParamError

        param = self._params()
        want = float32(value) if param_type == PARAM_TYPE_REAL32 else float(round(value))
        try:
            if param_type == PARAM_TYPE_REAL32:
                param.set_param_float(name, want)
            else:
                param.set_param_int(name, int(want))
        except ParamError as exc:
            raise _param_error(exc, f"setting {name} = {want:g}") from exc
        got = self.get_param(name, param_type)
        if got != want:
            raise MissionProtocolError(FailureKind.REFUSED,
                                       f"vehicle kept {name} = {got:g} instead of {want:g} (parameter not set)")
        return got

    def home(self) -> tuple[float, float, float] | None:
        """The vehicle's HOME_POSITION (lat, lon, AMSL m) from MAVSDK's Telemetry plugin, for the same home-vs-depot
        check as the pymavlink path (``upload.check_home``); None when none arrived within ``home_timeout``."""
        if self._telemetry is None:
            from mavsdk.plugins.telemetry import Telemetry

            self._telemetry = Telemetry(self._vehicle())
        telemetry = self._telemetry
        deadline = time.monotonic() + self.home_timeout
        while not self.cancel.is_set():
            h = telemetry.home()
            lat, lon, alt = float(h.latitude_deg), float(h.longitude_deg), float(h.absolute_altitude_m)
            if math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
                return lat, lon, alt if math.isfinite(alt) else 0.0
            if time.monotonic() > deadline:
                return None
            time.sleep(0.1)
        return None

    def close(self) -> None:
        if self._telemetry is not None:
            self._telemetry.destroy()
            self._telemetry = None
        if self._param is not None:
            self._param.destroy()
            self._param = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
