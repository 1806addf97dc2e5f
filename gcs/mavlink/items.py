"""Mission items as plain values (the fields of MISSION_ITEM_INT) and the autopilots' read-back rules.

A verifier must not compare byte for byte: ArduPilot changes frames, drops parameters it does not
store and turns item 0 into home (docs/mavlink.md, facts sheet section 7). ``normalise`` applies one
autopilot's storage rules so an uploaded and a downloaded item compare equal exactly when the
vehicle holds what was sent.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Literal

from gcs.mavlink.transport import Message, mavlink2

Autopilot = Literal["px4", "ardupilot"]


class MissionType(IntEnum):
    """MAV_MISSION_TYPE: each plan type is stored separately on the vehicle."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class Frame(IntEnum):
    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11


class Cmd(IntEnum):
    """The MAV_CMD values this product emits."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    NAV_SPLINE_WAYPOINT = 82
    DO_CHANGE_SPEED = 178
    NAV_FENCE_RETURN_POINT = 5000
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
    NAV_FENCE_CIRCLE_INCLUSION = 5003
    NAV_FENCE_CIRCLE_EXCLUSION = 5004
    NAV_RALLY_POINT = 5100


# Commands whose x / y / z are a position (the others carry no position: frame 2 or 0).
POSITIONAL = frozenset(
    {16, 17, 18, 19, 21, 22, 82, 5000, 5001, 5002, 5003, 5004, 5100}
)
FENCE_COMMANDS = frozenset({5000, 5001, 5002, 5003, 5004})


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT, without addressing; x / y are degrees * 1e7 in global frames."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MissionType.MISSION

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    def to_message(self, target_system: int, target_component: int) -> Message:
        return mavlink2.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x, self.y, self.z, self.mission_type,
        )

    @classmethod
    def from_message(cls, msg: Message) -> MissionItem:
        """From MISSION_ITEM_INT (or the legacy MISSION_ITEM, whose degrees are scaled here)."""
        if msg.get_type() == "MISSION_ITEM":
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x, y = msg.x, msg.y
        return cls(
            seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
            autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
            param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z,
            mission_type=getattr(msg, "mission_type", 0),
        )

    def renumbered(self, seq: int) -> MissionItem:
        return replace(self, seq=seq)


def f32(value: float) -> float:
    """The value a float32 wire field carries (NaN stays NaN)."""
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


def on_wire(item: MissionItem) -> MissionItem:
    """The item as MISSION_ITEM_INT can carry it: params and z rounded to float32."""
    return replace(
        item, param1=f32(item.param1), param2=f32(item.param2), param3=f32(item.param3),
        param4=f32(item.param4), z=f32(item.z),
    )


_INT_TO_FLOAT_FRAME: dict[int, int] = {
    Frame.GLOBAL_INT: Frame.GLOBAL,
    Frame.GLOBAL_RELATIVE_ALT_INT: Frame.GLOBAL_RELATIVE_ALT,
    Frame.GLOBAL_TERRAIN_ALT_INT: Frame.GLOBAL_TERRAIN_ALT,
}


def _u16(value: float) -> float:
    """A float param stored in ArduPilot's uint16 ``p1`` (C conversion: truncated toward zero)."""
    if not math.isfinite(value):
        return 0.0
    return float(math.trunc(value) % 65536)


def _u8(value: float) -> float:
    if not math.isfinite(value):
        return 0.0
    return float(math.trunc(value) % 256)


def _ardupilot_params(command: int, p: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The four params a real ArduCopter reports for ``command`` after storing ``p``.

    AP_Mission::mavlink_int_to_mission_cmd / mission_cmd_to_mavlink_int (4.7.0-dev, seen on SITL git
    2598e9d4b2e7): a mission command keeps only what fits its 15-byte record, so NAV_LAND's yaw
    direction comes back as +1 / -1 (``is_negative(param4)``, NaN counting as +1), its abort altitude
    and NAV_TAKEOFF's pitch as whole numbers, DO_CHANGE_SPEED's speed type as a byte.
    """
    p1, p2, p3, p4 = p
    if command in (Cmd.NAV_WAYPOINT, Cmd.NAV_SPLINE_WAYPOINT, Cmd.NAV_TAKEOFF):
        return (_u16(p1), 0.0, 0.0, 0.0)
    if command == Cmd.NAV_LAND:
        return (_u16(p1), 0.0, 0.0, -1.0 if p4 < 0 else 1.0)
    if command == Cmd.NAV_LOITER_TIME:
        return (_u16(p1), 0.0, -1.0 if p3 < 0 else 1.0, 1.0 if p4 > 0 else 0.0)
    if command == Cmd.NAV_RETURN_TO_LAUNCH:
        return (0.0, 0.0, 0.0, 0.0)
    if command == Cmd.DO_CHANGE_SPEED:
        return (_u8(p1), p2, p3, 0.0)
    return p


def normalise(item: MissionItem, autopilot: Autopilot) -> MissionItem:
    """The item as the autopilot stores and reports it back (idempotent), for comparison.

    ArduPilot (seen on a real ArduCopter, facts sheet section 7 and docs/mavlink.md): _INT frames come
    back as their non-INT twins, items without a position in frame 0, fence items with autocontinue 0,
    mission commands with only the parameters their storage keeps (``_ardupilot_params``) and the
    altitude in centimetres. PX4 stores MISSION_ITEM_INT fields as sent (float32 on the wire);
    'current' is not part of a plan.
    """
    item = replace(on_wire(item), current=0)
    if autopilot == "px4":  # PX4 v1.16.0 (recorded, tests/data/conformance/px4.json): yaw in [0, 360), no param3
        if item.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_LAND, Cmd.NAV_TAKEOFF) and not math.isnan(item.param4):
            item = replace(item, param4=f32(item.param4 % 360.0))
        if item.command == Cmd.NAV_WAYPOINT:
            item = replace(item, param3=0.0)
        if item.command in (Cmd.NAV_LAND, Cmd.NAV_TAKEOFF):  # abort altitude / pitch not kept
            item = replace(item, param1=0.0)
        if item.mission_type == MissionType.FENCE:
            item = replace(item, autocontinue=0)
        return item
    frame = int(_INT_TO_FLOAT_FRAME.get(item.frame, item.frame))
    if item.command not in POSITIONAL:
        frame = Frame.GLOBAL
    autocontinue = 0 if item.command in FENCE_COMMANDS else item.autocontinue
    p1, p2, p3, p4 = item.params
    if item.mission_type == MissionType.MISSION:
        p1, p2, p3, p4 = _ardupilot_params(item.command, item.params)
    z = round(item.z * 100.0) / 100.0
    return replace(item, frame=int(frame), autocontinue=autocontinue, param1=p1, param2=p2, param3=p3,
                   param4=p4, z=z)


def _close(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def same_item(sent: MissionItem, got: MissionItem, autopilot: Autopilot) -> str | None:
    """None when ``got`` is what the vehicle should report for ``sent``; else what differs."""
    a, b = normalise(sent, autopilot), normalise(got, autopilot)
    diffs: list[str] = []
    for name in ("seq", "frame", "command", "autocontinue", "x", "y", "mission_type"):
        if getattr(a, name) != getattr(b, name):
            diffs.append(f"{name} {getattr(a, name)} != {getattr(b, name)}")
    for name in ("param1", "param2", "param3", "param4"):
        if not _close(getattr(a, name), getattr(b, name), 1e-6):
            diffs.append(f"{name} {getattr(a, name)} != {getattr(b, name)}")
    if not _close(a.z, b.z, 0.0) and not abs(a.z - b.z) <= 0.011:
        diffs.append(f"z {a.z} != {b.z}")
    return "; ".join(diffs) if diffs else None


def compare_plans(sent: list[MissionItem], got: list[MissionItem], autopilot: Autopilot) -> str | None:
    """None when the downloaded plan matches the uploaded one item by item; else the first difference.

    On ArduPilot's mission type, seq 0 is home: its content is the vehicle's, never compared.
    """
    if len(sent) != len(got):
        return f"vehicle holds {len(got)} items, {len(sent)} were uploaded"
    for k, (s, g) in enumerate(zip(sent, got, strict=True)):
        if autopilot == "ardupilot" and k == 0 and s.mission_type == MissionType.MISSION:
            continue
        diff = same_item(s, g, autopilot)
        if diff is not None:
            return f"item {k} differs: {diff}"
    return None
