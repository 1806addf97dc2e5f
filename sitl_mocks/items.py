"""Mission items as a vehicle holds them, and how each autopilot stores and reports them back.

The storage rules are the real autopilots' (recorded in ``tests/data/conformance/*.json``, facts sheet
section 7, ``../shared/sitl/README.md``), written here without any help from the GCS:

- ArduCopter 4.7.0-dev: seq 0 of the mission is home (frame GLOBAL, AMSL); _INT frames come back as
  their float twins, items without a position in frame 0; fence and rally items with autocontinue 0;
  a mission command keeps what its 15-byte record holds: NAV_WAYPOINT / SPLINE / TAKEOFF their
  param1 as a whole number (hold, pitch) and nothing else; NAV_LOITER_TIME whole seconds, param3 as
  +1 / -1, param4 as 1 / 0; NAV_LAND its abort altitude (whole m) and param4 +1 / -1 (the sign of the
  yaw); DO_CHANGE_SPEED its speed type as a byte and no param4; altitudes in centimetres.
- PX4 v1.16: items stored as sent (float32 fields), but the yaw (param4) of NAV_WAYPOINT / LAND /
  TAKEOFF in [0, 360), NAV_WAYPOINT's param3 and NAV_LAND / TAKEOFF's param1 dropped; fence items
  with autocontinue 0.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from sitl_mocks.wire import Message, mavlink

Personality = Literal["px4", "ardupilot"]

NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
NAV_SPLINE_WAYPOINT, DO_CHANGE_SPEED = 82, 178
FENCE_RETURN, FENCE_POLY_IN, FENCE_POLY_OUT, FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT = 5000, 5001, 5002, 5003, 5004
RALLY_POINT = 5100
MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255

# Commands whose x / y / z are a position.
POSITIONAL = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 5000, 5001, 5002, 5003, 5004, 5100})
NAV_COMMANDS = frozenset({16, 17, 18, 19, 20, 21, 22, 31, 82, 93, 94})


def f32(value: float) -> float:
    """What a float32 field holds."""
    out: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return out


@dataclass(frozen=True)
class Item:
    """One stored mission item; x / y are degrees * 1e7 in global frames."""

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
    mission_type: int = MISSION

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    @classmethod
    def decode(cls, msg: Message) -> Item:
        """From MISSION_ITEM_INT, or the legacy MISSION_ITEM (degrees as float32, scaled here)."""
        legacy = msg.get_type() == "MISSION_ITEM"
        x, y = (round(msg.x * 1e7), round(msg.y * 1e7)) if legacy and msg.frame not in (1, 2, 4) else (
            int(msg.x), int(msg.y))
        return cls(seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
                   autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2, param3=msg.param3,
                   param4=msg.param4, x=x, y=y, z=msg.z, mission_type=getattr(msg, "mission_type", 0))

    def encode(self, target: tuple[int, int], legacy: bool, float32_degrees: bool = False) -> Message:
        """MISSION_ITEM_INT, or MISSION_ITEM (float degrees) when asked with the legacy MISSION_REQUEST.

        ``float32_degrees``: degrees computed in float32 (ArduPilot's ``lat * 1.0e-7f``), else in double.
        """
        if legacy:
            if self.frame in (1, 2, 4):
                x, y = float(self.x), float(self.y)
            elif float32_degrees:
                x = float(np.float32(self.x) * np.float32(1.0e-7))
                y = float(np.float32(self.y) * np.float32(1.0e-7))
            else:
                x, y = self.x / 1e7, self.y / 1e7
            return mavlink.MAVLink_mission_item_message(
                target[0], target[1], self.seq, self.frame, self.command, self.current, self.autocontinue,
                *self.params, x, y, self.z, self.mission_type)
        return mavlink.MAVLink_mission_item_int_message(
            target[0], target[1], self.seq, self.frame, self.command, self.current, self.autocontinue,
            *self.params, self.x, self.y, self.z, self.mission_type)


def _uint(value: float, bits: int) -> float:
    """A float param kept in an unsigned integer field of ArduPilot's 15-byte command record (C cast)."""
    if not math.isfinite(value):
        return 0.0
    return float(math.trunc(value) % (1 << bits))


def _ardupilot(item: Item) -> Item:
    positional = item.command in POSITIONAL
    frame = {5: 0, 6: 3, 11: 10}.get(item.frame, item.frame) if positional else 0
    p1, p2, p3, p4 = item.params
    mission = item.mission_type == MISSION
    if mission and item.command in (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT, NAV_TAKEOFF):
        p1, p2, p3, p4 = _uint(p1, 16), 0.0, 0.0, 0.0  # hold (whole s) / takeoff pitch; nothing else kept
    elif mission and item.command == NAV_LOITER_TIME:  # whole seconds, the direction of param3, param4 > 0
        p1, p2, p3, p4 = _uint(p1, 16), 0.0, -1.0 if p3 < 0 else 1.0, 1.0 if p4 > 0 else 0.0
    elif mission and item.command == NAV_LAND:  # abort altitude (whole m) and only the sign of the yaw
        p1, p2, p3, p4 = _uint(p1, 16), 0.0, 0.0, -1.0 if p4 < 0 else 1.0
    elif mission and item.command == NAV_RETURN_TO_LAUNCH:
        p1, p2, p3, p4 = 0.0, 0.0, 0.0, 0.0
    elif mission and item.command == DO_CHANGE_SPEED:  # speed type as a byte, no param4
        p1, p4 = _uint(p1, 8), 0.0
    autocontinue = 0 if item.mission_type in (FENCE, RALLY) else item.autocontinue
    x, y = (item.x, item.y) if positional else (0, 0)
    z = round(item.z * 100) / 100 if positional else 0.0
    return replace(item, frame=frame, autocontinue=autocontinue, param1=f32(p1), param2=f32(p2), param3=f32(p3),
                   param4=f32(p4), x=x, y=y, z=f32(z))


def stored(item: Item, personality: Personality, seq: int) -> Item:
    """The item as ``personality`` holds it at ``seq`` (what a download returns)."""
    item = replace(item, seq=seq, current=0)
    if personality == "px4":
        if item.command in (NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF) and not math.isnan(item.param4):
            item = replace(item, param4=f32(item.param4 % 360.0))  # yaw kept in [0, 360): -45 comes back 315
        if item.command in (NAV_LAND, NAV_TAKEOFF):
            item = replace(item, param1=0.0)  # neither the abort altitude nor the takeoff pitch is kept
        return item
    return _ardupilot(item)


def home_item(lat: float, lon: float, alt: float) -> Item:
    """ArduPilot's seq 0: the home position, frame GLOBAL, altitude AMSL."""
    return Item(seq=0, frame=0, command=NAV_WAYPOINT, autocontinue=1, x=round(lat * 1e7), y=round(lon * 1e7),
                z=f32(alt))
