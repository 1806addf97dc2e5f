"""Mission items as a vehicle holds them, and how each autopilot stores and reports them back.

The storage rules are the real autopilots' (recorded in ``tests/data/conformance/*.json``, facts sheet
section 7, ``../shared/sitl/README.md``), written here as tables without any help from the GCS: per
personality and command, what each of the four parameters becomes in the vehicle's storage.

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
from collections.abc import Callable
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
_GLOBAL_DEGREES = frozenset({0, 3, 5, 6, 10, 11})  # frames whose x / y are latitude / longitude


def f32(value: float) -> float:
    """What a float32 field holds."""
    out: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return out


def _param(k: int) -> property:
    """MAVLink's name for one of the four parameters (``param1`` is ``params[0]``)."""
    return property(lambda item: float(item.params[k]))


@dataclass(frozen=True)
class Item:
    """One stored item: the command, where (x / y degrees * 1e7 in global frames, z) and its parameters;
    ``seq`` / ``current`` are where it sits in the plan."""

    command: int
    frame: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION
    autocontinue: int = 1
    seq: int = 0
    current: int = 0

    # MAVLink's names for the four parameters
    param1, param2, param3, param4 = _param(0), _param(1), _param(2), _param(3)

    @classmethod
    def decode(cls, msg: Message) -> Item:
        """From MISSION_ITEM_INT, or the legacy MISSION_ITEM (degrees as float32, scaled here)."""
        if msg.get_type() == "MISSION_ITEM" and msg.frame in _GLOBAL_DEGREES:
            where = (round(msg.x * 1e7), round(msg.y * 1e7))
        else:
            where = (int(msg.x), int(msg.y))
        return cls(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3, msg.param4), *where, msg.z,
                   getattr(msg, "mission_type", 0), msg.autocontinue, msg.seq, msg.current)

    def encode(self, target: tuple[int, int], legacy: bool, float32_degrees: bool = False) -> Message:
        """MISSION_ITEM_INT, or MISSION_ITEM (float degrees) when asked with the legacy MISSION_REQUEST.

        ``float32_degrees``: degrees computed in float32 (ArduPilot's ``lat * 1.0e-7f``), else in double.
        """
        head = (*target, self.seq, self.frame, self.command, self.current, self.autocontinue, *self.params)
        if not legacy:
            return mavlink.MAVLink_mission_item_int_message(*head, self.x, self.y, self.z, self.mission_type)
        if self.frame not in _GLOBAL_DEGREES:
            x, y = float(self.x), float(self.y)
        elif float32_degrees:
            x, y = (float(np.float32(v) * np.float32(1.0e-7)) for v in (self.x, self.y))
        else:
            x, y = self.x / 1e7, self.y / 1e7
        return mavlink.MAVLink_mission_item_message(*head, x, y, self.z, self.mission_type)


# --------------------------------------------------------------------------------------------------
# storage rules: one function per parameter slot, per command, per autopilot

Rule = Callable[[float], float]


def keep(v: float) -> float:
    return v


def zero(v: float) -> float:
    return 0.0


def whole16(v: float) -> float:
    """A float kept in a uint16 of ArduPilot's command record (C cast: truncated, wrapped)."""
    return float(math.trunc(v) % (1 << 16)) if math.isfinite(v) else 0.0


def byte(v: float) -> float:
    """A float kept in a uint8 of ArduPilot's command record."""
    return float(math.trunc(v) % (1 << 8)) if math.isfinite(v) else 0.0


def sign(v: float) -> float:
    return -1.0 if v < 0 else 1.0


def positive(v: float) -> float:
    return 1.0 if v > 0 else 0.0


def yaw360(v: float) -> float:
    """PX4 keeps a yaw in [0, 360): -45 comes back 315 (NaN, 'unchanged', as it is)."""
    return v if math.isnan(v) else v % 360.0


_HOLD_ONLY = (whole16, zero, zero, zero)
ARDUCOPTER_MISSION_RULES: dict[int, tuple[Rule, Rule, Rule, Rule]] = {
    NAV_WAYPOINT: _HOLD_ONLY, NAV_SPLINE_WAYPOINT: _HOLD_ONLY, NAV_TAKEOFF: _HOLD_ONLY,
    NAV_LOITER_TIME: (whole16, zero, sign, positive),
    NAV_LAND: (whole16, zero, zero, sign),  # abort altitude (whole m), the sign of the yaw
    NAV_RETURN_TO_LAUNCH: (zero, zero, zero, zero),
    DO_CHANGE_SPEED: (byte, keep, keep, zero),
}
PX4_RULES: dict[int, tuple[Rule, Rule, Rule, Rule]] = {
    NAV_WAYPOINT: (keep, keep, zero, yaw360),  # the pass radius is not kept
    NAV_LAND: (zero, keep, keep, yaw360),
    NAV_TAKEOFF: (zero, keep, keep, yaw360),
}
FLOAT_TWIN = {5: 0, 6: 3, 11: 10}  # an _INT frame and the float frame ArduCopter stores (and legacy reads carry)


def _apply(rules: tuple[Rule, Rule, Rule, Rule] | None, params: tuple[float, ...]) -> tuple[float, float, float, float]:
    p = params if rules is None else tuple(rule(v) for rule, v in zip(rules, params, strict=True))
    return (f32(p[0]), f32(p[1]), f32(p[2]), f32(p[3]))


def stored(item: Item, personality: Personality, seq: int) -> Item:
    """The item as ``personality`` holds it at ``seq`` (what a download returns)."""
    item = replace(item, seq=seq, current=0)
    if personality == "px4":
        return replace(item, params=_apply(PX4_RULES.get(item.command), item.params),
                       autocontinue=0 if item.mission_type == FENCE else item.autocontinue)
    mission = item.mission_type == MISSION
    rules = ARDUCOPTER_MISSION_RULES.get(item.command) if mission else None
    if item.command not in POSITIONAL:  # no position: frame 0, nothing where
        return replace(item, frame=0, params=_apply(rules, item.params), x=0, y=0, z=0.0,
                       autocontinue=item.autocontinue if mission else 0)
    return replace(item, frame=FLOAT_TWIN.get(item.frame, item.frame), params=_apply(rules, item.params),
                   z=f32(round(item.z * 100) / 100), autocontinue=item.autocontinue if mission else 0)


def home_item(lat: float, lon: float, alt: float) -> Item:
    """ArduPilot's seq 0: the home position, frame GLOBAL, altitude AMSL."""
    return Item(NAV_WAYPOINT, 0, x=round(lat * 1e7), y=round(lon * 1e7), z=f32(alt))
