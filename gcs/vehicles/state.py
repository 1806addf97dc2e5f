"""A vehicle's live state, read only from the messages it sends itself (never from what the GCS asked for).

``LiveState.apply(msg)`` folds one decoded message in: HEARTBEAT (autopilot personality, armed, mode),
AUTOPILOT_VERSION, GPS_RAW_INT (fix), HOME_POSITION, GLOBAL_POSITION_INT, SYS_STATUS / BATTERY_STATUS
(battery), MISSION_CURRENT (current item, the vehicle's plan id). Pure: no I/O, the caller dates it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Literal

from gcs.jsontypes import JsonObject
from gcs.mavlink.transport import Message, mavlink2

Autopilot = Literal["px4", "ardupilot"]

# PX4 custom_mode: main mode in bits 16-23, sub mode (AUTO) in bits 24-31 (px4_custom_mode.h)
_PX4_MAIN = {1: "manual", 2: "altctl", 3: "posctl", 5: "acro", 6: "offboard", 7: "stabilized", 8: "rattitude"}
_PX4_AUTO = {1: "ready", 2: "takeoff", 3: "hold", 4: "mission", 5: "rtl", 6: "land", 8: "follow", 9: "precland"}
# ArduCopter's mode numbers (ArduCopter/mode.h)
_APM = {0: "stabilize", 1: "acro", 2: "alt_hold", 3: "mission", 4: "guided", 5: "hold", 6: "rtl", 7: "circle",
        9: "land", 16: "poshold", 17: "brake", 21: "smart_rtl"}


def mode_name(autopilot: Autopilot | None, custom_mode: int) -> str:
    """The mode's name on one vocabulary for both stacks: mission, hold, rtl, land, offboard / guided, ..."""
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == 4:
            return _PX4_AUTO.get(sub, f"auto.{sub}")
        return _PX4_MAIN.get(main, f"px4.{main}")
    if autopilot == "ardupilot":
        return _APM.get(custom_mode, f"ardupilot.{custom_mode}")
    return f"custom.{custom_mode}"


def _version(sw: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version: major.minor.patch in the top three bytes, release type below."""
    kind = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}.get(sw & 0xFF, "")
    return f"{(sw >> 24) & 0xFF}.{(sw >> 16) & 0xFF}.{(sw >> 8) & 0xFF}{kind}"


@dataclass
class Position:
    lat: float
    lon: float
    alt: float  # AMSL, metres
    relative_alt: float  # above home, metres
    velocity: tuple[float, float, float]  # east, north, up, m/s
    time_boot: float  # the vehicle's clock, s


@dataclass
class LiveState:
    """What one vehicle last said about itself; ``None`` where it has not said it yet."""

    system_id: int
    autopilot: Autopilot | None = None  # from its HEARTBEAT (unless configured otherwise)
    vehicle_type: int | None = None
    version: str | None = None  # AUTOPILOT_VERSION flight software
    armed: bool | None = None
    mode: str | None = None
    custom_mode: int | None = None
    system_status: int | None = None
    gps_fix: int | None = None  # GPS_RAW_INT.fix_type (3 = 3D fix)
    satellites: int | None = None
    home: tuple[float, float, float] | None = None  # lat, lon, AMSL alt
    position: Position | None = None
    battery_remaining: float | None = None  # percent
    voltage: float | None = None  # volts
    mission_seq: int | None = None  # MISSION_CURRENT.seq
    mission_total: int | None = None
    mission_state: int | None = None
    plan_id: int | None = None  # MISSION_CURRENT.mission_id (0: the stack does not send it)
    last_heartbeat: float | None = None  # the caller's clock (time.time()) at the last HEARTBEAT
    reached: list[int] = field(default_factory=list)  # MISSION_ITEM_REACHED seqs, newest last (bounded)
    messages: int = 0

    def apply(self, msg: Message, now: float) -> bool:
        """Fold one message in; True when it was this vehicle's and changed something worth showing."""
        if msg.get_srcSystem() != self.system_id:
            return False
        self.messages += 1
        fold = _FOLDS.get(msg.get_type())
        return fold is not None and fold(self, msg, now)

    def _heartbeat(self, msg: Message, now: float) -> bool:
        if msg.type == mavlink2.MAV_TYPE_GCS or msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return False  # a component that is not the autopilot (a camera, a companion, another GCS)
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_PX4:
            self.autopilot = "px4"
        elif msg.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            self.autopilot = "ardupilot"
        self.vehicle_type = int(msg.type)
        self.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(msg.custom_mode)
        self.mode = mode_name(self.autopilot, self.custom_mode)
        self.system_status = int(msg.system_status)
        self.last_heartbeat = now
        return True

    def _autopilot_version(self, msg: Message, now: float) -> bool:
        self.version = _version(int(msg.flight_sw_version))
        return True

    def _gps_raw_int(self, msg: Message, now: float) -> bool:
        self.gps_fix, self.satellites = int(msg.fix_type), int(msg.satellites_visible)
        return True

    def _home_position(self, msg: Message, now: float) -> bool:
        self.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        return True

    def _global_position_int(self, msg: Message, now: float) -> bool:
        self.position = Position(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, msg.relative_alt / 1000.0,
                                 (msg.vy / 100.0, msg.vx / 100.0, -msg.vz / 100.0), msg.time_boot_ms / 1000.0)
        return True

    def _sys_status(self, msg: Message, now: float) -> bool:
        if msg.battery_remaining >= 0:
            self.battery_remaining = float(msg.battery_remaining)
        if msg.voltage_battery != 0xFFFF:
            self.voltage = msg.voltage_battery / 1000.0
        return True

    def _battery_status(self, msg: Message, now: float) -> bool:
        if msg.battery_remaining >= 0:
            self.battery_remaining = float(msg.battery_remaining)
        cells = [v for v in msg.voltages if v != 0xFFFF]
        if cells:
            self.voltage = sum(cells) / 1000.0
        return True

    def _mission_current(self, msg: Message, now: float) -> bool:
        self.mission_seq = int(msg.seq)
        self.mission_total = int(getattr(msg, "total", 0)) if getattr(msg, "total", 65535) != 65535 else None
        self.mission_state = int(getattr(msg, "mission_state", 0)) or None
        self.plan_id = int(getattr(msg, "mission_id", 0)) or None
        return True

    def _mission_item_reached(self, msg: Message, now: float) -> bool:
        self.reached = [*self.reached[-63:], int(msg.seq)]
        return True

    def connected(self, now: float, lost_after: float) -> bool:
        return self.last_heartbeat is not None and now - self.last_heartbeat <= lost_after

    def as_dict(self) -> JsonObject:
        return asdict(self)


_FOLDS: dict[str, Callable[[LiveState, Message, float], bool]] = {
    "HEARTBEAT": LiveState._heartbeat,
    "AUTOPILOT_VERSION": LiveState._autopilot_version,
    "GPS_RAW_INT": LiveState._gps_raw_int,
    "HOME_POSITION": LiveState._home_position,
    "GLOBAL_POSITION_INT": LiveState._global_position_int,
    "SYS_STATUS": LiveState._sys_status,
    "BATTERY_STATUS": LiveState._battery_status,
    "MISSION_CURRENT": LiveState._mission_current,
    "MISSION_ITEM_REACHED": LiveState._mission_item_reached,
}
"""How ``LiveState.apply`` folds in each message type it reads (one method a type); others are ignored."""
