"""A mock MAVLink vehicle: the vehicle side of the mission / fence / rally protocols and a kinematic flight.

Two personalities, built to behave like the real stacks (facts sheet sections 3 and 7):
- ``px4``: seq 0 is the first item, items stored as sent, NAV_SPLINE_WAYPOINT refused, a CRC32 plan id
  per plan type, OFFBOARD mode from SET_POSITION_TARGET_LOCAL_NED (stream must run before the switch).
- ``ardupilot``: asks for items with the legacy MISSION_REQUEST, seq 0 is home, frames and parameters
  stored the ArduCopter way, NO_SPACE until booted, GUIDED mode from SET_POSITION_TARGET_GLOBAL_INT.

Simulated time runs ``speedup`` times faster than the wall clock (like SITL's --speedup) and every
timestamp it sends (time_boot_ms) is simulated time. Uploads are atomic: a failed transfer leaves
the previous plan in place.
"""

from __future__ import annotations

import bisect
import math
import struct
import threading
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from sitl_mocks import items as cmd
from sitl_mocks.faults import Faults, FaultyPort
from sitl_mocks.flight import NAVIGATION_PARAMETERS, Body, Navigation, SCurveChain, follow_leg
from sitl_mocks.geodesy import HomeFrame
from sitl_mocks.items import Item, home_item, stored
from sitl_mocks.items import Personality as Personality
from sitl_mocks.wire import Codec, Looping, Message, MissionAck, MissionCount, MissionCurrent, Port, mavlink

mavlink2 = mavlink  # the shipped pymavlink dialect (ardupilotmega, a superset of common)

# Flight modes of the mock, and how each autopilot encodes them in HEARTBEAT.custom_mode.
HOLD, MISSION, OFFBOARD, RTL, LAND = "hold", "mission", "offboard", "rtl", "land"
_PX4_MODES = {  # (main mode, sub mode); custom_mode = main << 16 | sub << 24
    HOLD: (4, 3), MISSION: (4, 4), OFFBOARD: (6, 0), RTL: (4, 5), LAND: (4, 6),
}
_APM_MODES = {HOLD: 17, MISSION: 3, OFFBOARD: 4, RTL: 6, LAND: 9}  # BRAKE, AUTO, GUIDED, RTL, LAND
# other modes the stacks accept and report, flown here as a hold: ArduCopter STABILIZE, ALT_HOLD, LOITER,
# POSHOLD (the pilot's modes: the mock's pilot holds the sticks centred; a real SITL without RC input sinks
# in them); PX4 AUTO.TAKEOFF, POSCTL, ALTCTL, MANUAL
_APM_OTHER_MODES = {0, 2, 5, 16}
_PX4_OTHER_MODES = {(4, 2), (3, 0), (2, 0), (1, 0)}

_ACCEPTED, _DENIED, _UNSUPPORTED = 0, 2, 3  # MAV_RESULT
_REAL32, _INT8, _INT32 = 9, 2, 6  # MAV_PARAM_TYPE
# A few parameters per personality: name -> (MAV_PARAM_TYPE, default), the stacks' own defaults.
PARAMETERS: dict[str, dict[str, tuple[int, float]]] = {
    "px4": {"GF_MAX_VER_DIST": (_REAL32, 0.0), "GF_MAX_HOR_DIST": (_REAL32, 0.0), "GF_ACTION": (_INT32, 2.0),
            "COM_OF_LOSS_T": (_REAL32, 1.0), "MIS_TAKEOFF_ALT": (_REAL32, 2.5)},  # COM_OF_LOSS_T: see FlightParams
    "ardupilot": {"FENCE_ENABLE": (_INT8, 0.0), "FENCE_TYPE": (_INT8, 7.0), "FENCE_ACTION": (_INT8, 1.0),
                  "FENCE_ALT_MAX": (_REAL32, 100.0), "FENCE_MARGIN": (_REAL32, 2.0)},
}
for _name, _table in NAVIGATION_PARAMETERS.items():  # and the navigation each flies by (sitl_mocks.flight)
    PARAMETERS[_name] = {**PARAMETERS[_name], **{k: v for k, v in _table.items() if k not in PARAMETERS[_name]}}
# The largest MISSION_COUNT each stack starts a transfer for, per mission type (recorded, see
# tests/data/conformance: ArduCopter 4.7.0-dev SITL, PX4 v1.16.0 SITL); more is answered NO_SPACE.
CAPACITY: dict[str, dict[int, int]] = {
    "ardupilot": {0: 650, 1: 70, 2: 46},
    "px4": {0: 10000, 1: 64, 2: 32},
}

# ArduCopter's fence storage (StorageManager copter areas; AC_PolyFence_loader: a 4-byte header, 2 + 8 n
# bytes per polygon of n vertices, 13 per circle, 9 for the return point): one polygon of 69 vertices fits,
# 70 do not (recorded: MAV_MISSION_ERROR after the whole transfer, the old fence kept)
AP_FENCE_STORAGE = 560


def fence_bytes(items: list[Item]) -> int:
    """The bytes a fence takes in ArduCopter's storage."""
    total, k = 4, 0
    while k < len(items):
        c = items[k].command
        if c in (cmd.FENCE_POLY_IN, cmd.FENCE_POLY_OUT):
            n = max(1, int(items[k].param1))
            total += 2 + 8 * n
            k += n
            continue
        total += 13 if c in (cmd.FENCE_CIRCLE_IN, cmd.FENCE_CIRCLE_OUT) else 9
        k += 1
    return total


_INT_RANGE = {_INT8: (-128, 127), _INT32: (-(2**31), 2**31 - 1)}


@dataclass
class FlightParams:
    """The airframe's limits, above whatever its parameters ask (the navigation itself is flown by the
    autopilot's parameters, see ``sitl_mocks.flight``), and the offboard failsafe."""

    max_speed: float = 20.0
    max_accel: float = 6.0
    climb_rate: float = 8.0  # the airframe's vertical speed, either way
    # PX4's COM_OF_LOSS_T at boot (sim s without setpoints before its offboard failsafe; a PARAM_SET changes
    # it, as on the real one). None: what PX4 v1.16.0's SITL start script sets, PX4_SIM_SPEED_FACTOR x 1 s
    # (etc/init.d-posix/rcS; recorded 5 at 5x)
    offboard_timeout: float | None = None
    # the share of its navigation's speed the airframe holds in steady flight: PX4 v1.16's SIH quadcopter
    # flies 0.90 of MPC_XY_CRUISE / DO_CHANGE_SPEED (7.2 m/s of 8 on the city flight, 4.2 of 5 on the
    # conformance flight); ArduCopter's SITL copter its WPNAV_SPEED (None: the personality's)
    speed_held: float | None = None
    battery_drain: float = 0.02  # percent of the battery per simulated second armed
    # PX4: the airframe's linear air drag per unit of mass (1/s; PX4 v1.16.0's SIH quadcopter: SIH_KDV 1 N s/m
    # over SIH_MASS 1 kg), reported as SIH_KDV / SIH_MASS. With drag the mock flies OFFBOARD through PX4's own
    # position / velocity PID (``px4_offboard_step``): the velocity integrator carries the drag, as on the SITL.
    # 0: a drag-free airframe, flown by the plain position loop
    drag: float = 0.0


@dataclass
class TelemetrySample:
    """One logged physics step (simulated seconds since boot, local ENU at home)."""

    t: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    mode: str
    current: int
    armed: bool


@dataclass
class _Transfer:
    mission_type: int
    count: int
    partner: tuple[int, int]
    expected: int = 0
    items: list[Item] = field(default_factory=list)
    last_activity: float = 0.0
    retries: int = 0


class _OfBody:
    """A vehicle's position / velocity: its ``Body``'s (a velocity set to rest also ends the acceleration)."""

    def __init__(self, attr: str) -> None:
        self.attr = attr

    def __get__(self, vehicle: MockVehicle, owner: type | None = None) -> np.ndarray:
        value: np.ndarray = getattr(vehicle.body, self.attr)
        return value

    def __set__(self, vehicle: MockVehicle, value: np.ndarray) -> None:
        setattr(vehicle.body, self.attr, value)
        if self.attr == "v" and not np.any(value):
            vehicle.body.a = np.zeros(3)


class MockVehicle(Looping):
    """One simulated vehicle on one transport; ``start()`` runs it in a daemon thread."""

    def __init__(
        self,
        port: Port,
        system_id: int = 1,
        personality: Personality = "px4",
        home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        speedup: float = 1.0,
        faults: Faults | None = None,
        flight: FlightParams | None = None,
        item_timeout: float = 0.25,
        item_retries: int = 5,
        boot_time: float | None = None,
        signing_key: bytes | None = None,
        ready_time: float = 0.0,
    ) -> None:
        self.faults = faults or Faults()
        self.port = FaultyPort(port, self.faults)
        self.link = Codec(self.port, system_id, 1, signing_key)
        self.system_id = system_id
        self.personality: Personality = personality
        self.home = home
        self.frame = HomeFrame(*home)
        self.speedup = speedup
        self.params = flight or FlightParams()
        self.item_timeout = item_timeout
        self.item_retries = item_retries
        self.boot_time = boot_time if boot_time is not None else (2.5 if personality == "ardupilot" else 0.5)
        self.ready_time = max(ready_time, self.boot_time)
        self._init_protocol()
        self._init_parameters()
        self._init_runtime()

    def _init_protocol(self) -> None:
        """The stored plans, the transfer in progress and the streams, as a freshly booted stack has them."""
        personality, home = self.personality, self.home
        # a fresh ArduPilot holds its home as a one-item mission (count 1); after a clear it holds nothing
        self.plans: dict[int, list[Item]] = {0: [home_item(*home)] if personality == "ardupilot" else [], 1: [], 2: []}
        self._reading: dict[int, bool] = {}  # PX4: a download session is open for that plan type
        self._read_next: dict[int, int] = {}
        self._read_since: dict[int, float] = {}
        # streamed messages: id -> interval (sim s). PX4 streams position and mission progress unasked;
        # ArduCopter (README, recorded) only what MAV_CMD_SET_MESSAGE_INTERVAL asked for
        self.streams: dict[int, float] = {33: 0.1, 42: 1.0, 1: 1.0, 24: 1.0} if personality == "px4" else {}
        self.battery = 100.0  # percent (SYS_STATUS.battery_remaining); drains while armed, tests may set it
        self.gps_fix: int | None = None  # None: 3 (3D fix) once ready, 0 before; tests may set it
        self._next_status: dict[int, float] = {}
        self._int_mode = False  # PX4: MISSION_*_INT seen last from the GCS (else legacy MISSION_REQUEST / ITEM)
        self.plan_ids: dict[int, int] = {0: 0, 1: 0, 2: 0}
        self.transfer: _Transfer | None = None
        self._last_done: dict[int, tuple[int, tuple[int, int]]] = {}  # type -> (count, partner)

    def _init_parameters(self) -> None:
        """The stack's parameters; PX4's offboard timeout and SIH airframe follow ``FlightParams``."""
        personality = self.personality
        self.param_types = {name: t for name, (t, _) in PARAMETERS[personality].items()}
        self.param_values = {name: v for name, (_, v) in PARAMETERS[personality].items()}
        if personality == "px4":
            loss = self.params.offboard_timeout
            self.param_values["COM_OF_LOSS_T"] = float(np.float32(loss if loss is not None else self.speedup * 1.0))
            self.param_types.update({"SIH_KDV": _REAL32, "SIH_MASS": _REAL32})
            self.param_values.update({"SIH_KDV": float(np.float32(self.params.drag)), "SIH_MASS": 1.0})

    def _init_runtime(self) -> None:
        """Logs, the thread, the flight state and the simulated clock at boot."""
        self.log: list[TelemetrySample] = []
        self.setpoint_log: list[tuple[float, float]] = []  # (sim time received, sender's time stamp s)
        self.events: list[tuple[float, str]] = []
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rebooted = False
        self.stalled_until = 0.0  # time.monotonic() until which the vehicle handles nothing (Faults.stall_at_item)
        self._deferred: list[Message] = []
        self._reset_flight()
        self.sim_time = 0.0
        self._boot_sim = 0.0
        self._sim_wall: float | None = None  # time.monotonic() at which sim_time was current
        self.wall_start = 0.0  # time.monotonic() at simulated time 0: sim time = (wall - this) * speedup

    # ---------------------------------------------------------------------------------------
    # lifecycle

    def start(self) -> MockVehicle:
        self.start_loop(f"mock-vehicle-{self.system_id}")
        return self

    def stop(self) -> None:
        self.stop_loop(5.0)
        self.link.close()

    def __enter__(self) -> MockVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    position = _OfBody("p")  # ENU m at home
    velocity = _OfBody("v")

    def navigation(self) -> Navigation:
        """The navigation limits of the parameters the vehicle holds now, the airframe's caps above them."""
        nav = Navigation.of(self.personality, self.param_values)
        up, cap = min(nav.speed_up, self.params.climb_rate), self.params.climb_rate
        held = self.params.speed_held if self.params.speed_held is not None else SPEED_HELD[self.personality]
        nav = replace(nav, speed=min(self.cruise_speed or nav.speed, self.params.max_speed) * held,
                      speed_up=up * held, speed_down=min(nav.speed_down, cap) * held,
                      accel=min(nav.accel, self.params.max_accel),
                      accel_z=min(nav.accel_z, self.params.max_accel), takeoff_speed=min(nav.takeoff_speed, cap))
        return nav

    def _reset_flight(self) -> None:
        self.body = Body()
        self.armed = False
        self.mode = HOLD
        self.custom_mode: int | None = None
        self.current = 1 if self.personality == "ardupilot" else 0
        self.cruise_speed: float | None = None  # DO_CHANGE_SPEED's, else the parameters'
        self._leg_start: np.ndarray | None = None
        self._phase_since = 0.0
        self._guided_takeoff: float | None = None  # ArduCopter GUIDED: the NAV_TAKEOFF height being climbed to
        self.hold_until: float | None = None
        self.landed = True
        self._started = False  # ArduCopter: MISSION_START received since the vehicle was last on the ground
        self.mission_finished = False
        self._nav_phase = ""
        self._wpnav = SCurveChain()  # ArduCopter's waypoint legs in a mission
        self.setpoint: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._setpoint_times: list[float] = []
        self._last_setpoint = -1e9
        # setpoints on the sender's clock: (stamp s, pos, vel, acc) sorted by stamp, and the clock's offset
        self._timed: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._offsets: list[tuple[float, float]] = []  # (receipt sim time, receipt - stamp)
        self.setpoint_offset: float | None = None  # sim time - sender's stamp, least-delayed estimate
        self.hold_position = np.zeros(3)
        self._vel_int = np.zeros(3)  # PX4 OFFBOARD with drag: the velocity PID's integral (m/s^2)

    def reboot(self) -> None:
        """Restart: transfers and flight state are lost, stored plans survive, time_boot_ms restarts."""
        with self._lock:
            self.transfer = None
            self._reset_flight()
            self._boot_sim = self.sim_time
            self.events.append((self.sim_time, "reboot"))

    @property
    def booted(self) -> bool:
        return self.sim_time - self._boot_sim >= self.boot_time

    @property
    def time_boot_ms(self) -> int:
        return int((self.sim_time - self._boot_sim) * 1000) & 0xFFFFFFFF

    def stored(self, mission_type: int = 0) -> list[Item]:
        """The plan of one type as the vehicle holds it (a copy)."""
        with self._lock:
            return list(self.plans[mission_type])

    # ---------------------------------------------------------------------------------------
    # the loop

    def _run(self) -> None:
        last = self.wall_start = time.monotonic()
        next_hb = next_pos = next_cur = 0.0
        last_pos_wall = 0.0
        while not self._stop.is_set():
            if time.monotonic() < self.stalled_until:  # a busy autopilot: what arrives waits, the clock runs
                time.sleep(0.004)
                msg = None
            else:
                msg = self._deferred.pop(0) if self._deferred else self.link.recv(0.004)
            with self._lock:
                self._sim_wall = last  # the wall instant of sim_time (see sim_now)
                # everything that arrived is handled before physics runs (like an autopilot's loop),
                # so after a stall the latest setpoint, not the oldest queued one, drives the catch-up
                for _ in range(200):
                    if msg is None:
                        break
                    try:
                        self._handle(msg)
                    except Exception as exc:  # a malformed message must not kill the vehicle
                        self.events.append((self.sim_time, f"error handling {msg.get_type()}: {exc}"))
                    msg = self.link.recv(0.0)
                now = time.monotonic()
                dt = (now - last) * self.speedup
                last = now
                self._advance(dt)
                self._transfer_timeout(now)
                if not self.booted and self.sim_time - self._boot_sim < self.boot_time / 2:
                    continue  # booting: silent
                if self.sim_time >= next_hb:
                    next_hb = self.sim_time + 1.0
                    self._send_heartbeat()
                pos_every = self.streams.get(33)
                if pos_every is not None and self.sim_time >= next_pos and now - last_pos_wall >= 0.02:
                    next_pos = self.sim_time + pos_every
                    last_pos_wall = now
                    self._send_position()
                cur_every = self.streams.get(42)
                if cur_every is not None and self.sim_time >= next_cur:
                    next_cur = self.sim_time + cur_every
                    self._send_mission_current()
                self._send_status_streams()

    def _advance(self, dt: float) -> None:
        """Step the physics in sub-steps of at most 20 ms simulated time."""
        while dt > 1e-9:
            h = min(dt, 0.02)
            self.sim_time += h
            dt -= h
            self._step(h)
            if self.armed:
                self.battery = max(0.0, self.battery - h * self.params.battery_drain)
            self.log.append(TelemetrySample(
                self.sim_time, (float(self.position[0]), float(self.position[1]), float(self.position[2])),
                (float(self.velocity[0]), float(self.velocity[1]), float(self.velocity[2])),
                self.mode, self.current, self.armed))

    def _send(self, msg: Message) -> None:
        self.link.send(msg)

    # ---------------------------------------------------------------------------------------
    # telemetry

    def _custom_mode(self) -> int:
        if self.custom_mode is not None:
            return self.custom_mode
        if self.personality == "px4":
            main, sub = _PX4_MODES[self.mode]
            return (main << 16) | (sub << 24)
        return _APM_MODES[self.mode]

    def _send_heartbeat(self) -> None:
        autopilot = mavlink2.MAV_AUTOPILOT_PX4 if self.personality == "px4" else mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        if not self.booted:
            status = mavlink2.MAV_STATE_BOOT
        else:
            status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        self._send(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, autopilot, base, self._custom_mode(), status, 3))

    def lla(self) -> tuple[float, float, float]:
        lat, lon, _ = self.frame.to_geodetic(self.position)
        return lat, lon, self.home[2] + float(self.position[2])

    def _send_position(self) -> None:
        lat, lon, alt = self.lla()
        v = self.velocity
        self._send(mavlink2.MAVLink_global_position_int_message(
            self.time_boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round(self.position[2] * 1000), round(v[1] * 100), round(v[0] * 100), round(-v[2] * 100), 65535))

    def _send_status_streams(self) -> None:
        """SYS_STATUS (battery) and GPS_RAW_INT (fix) at their asked intervals (PX4 streams both unasked)."""
        for msg_id in (1, 24, 242):
            every = self.streams.get(msg_id)
            if every is None or self.sim_time < self._next_status.get(msg_id, 0.0):
                continue
            self._next_status[msg_id] = self.sim_time + every
            if msg_id == 1:
                self._send(mavlink2.MAVLink_sys_status_message(
                    0, 0, 0, 500, round(11100 + 15 * self.battery), -1, max(0, min(100, round(self.battery))),
                    0, 0, 0, 0, 0, 0))
            elif msg_id == 242:
                if self.ready:  # both stacks stream HOME_POSITION when asked, once they have one
                    self._send_home()
            else:
                fix = self.gps_fix if self.gps_fix is not None else (3 if self.ready else 0)
                lat, lon, alt = self.lla()
                self._send(mavlink2.MAVLink_gps_raw_int_message(
                    int(self.sim_time * 1e6), fix, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                    80, 120, 0, 65535, 12 if fix >= 3 else 0))

    def _send_mission_current(self) -> None:
        n = len(self.plans[0])
        total = n - 1 if self.personality == "ardupilot" and n else n
        state = 1 if n == 0 else (5 if self.mission_finished else (3 if self.mode == MISSION else 2))
        self._send(MissionCurrent(self.current, total if n else 65535, state, 1 if self.mode == MISSION else 0,
                                  self.plan_id(0), self.plan_id(1), self.plan_id(2)))

    # ---------------------------------------------------------------------------------------
    # protocol

    def _addressed(self, msg: Message) -> bool:
        target = getattr(msg, "target_system", None)
        return target is None or target in (0, self.system_id)

    def _handle(self, msg: Message) -> None:
        if not self._addressed(msg):
            return
        kind = msg.get_type()
        if kind in ("MISSION_ITEM_INT", "MISSION_REQUEST_INT", "MISSION_ITEM", "MISSION_REQUEST"):
            self._int_mode = kind.endswith("_INT")
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_ACK": self._on_mission_ack,
            "MISSION_SET_CURRENT": self._on_set_current,
            "COMMAND_LONG": self._on_command,
            "PARAM_SET": self._on_param_set,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint_global,
        }.get(kind)
        if handler is not None:
            handler(msg)

    def plan_id(self, mission_type: int) -> int:
        """The id of the stored plan of one type as sent on the wire (PX4 only; ArduPilot has none: 0)."""
        return self.plan_ids.get(mission_type, 0) if self.personality == "px4" else 0

    def _ack(self, partner: tuple[int, int], code: int, mission_type: int) -> None:
        # an accepted upload carries the new plan's id (MISSION_ACK.opaque_id, MAVLink 2 extension)
        opaque = self.plan_id(mission_type) if code == 0 and mission_type in (0, 1, 2) else 0
        self._send(MissionAck(partner[0], partner[1], code, mission_type, opaque))

    def _request(self, t: _Transfer) -> None:
        t.last_activity = time.monotonic()
        # ArduCopter always asks with the legacy MISSION_REQUEST; PX4 with the kind the GCS used last (recorded)
        legacy = self.personality == "ardupilot" or not self._int_mode
        cls = mavlink2.MAVLink_mission_request_message if legacy else mavlink2.MAVLink_mission_request_int_message
        self._send(cls(t.partner[0], t.partner[1], t.expected, t.mission_type))

    def _item_limit(self, mission_type: int) -> int:
        if self.faults.item_limit is not None:
            return self.faults.item_limit
        return CAPACITY[self.personality][mission_type]

    def _on_count(self, msg: Message) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in (0, 1, 2):
            self._ack(partner, 1, mtype)
            return
        if not self.booted:
            self._ack(partner, 4, mtype)  # ArduCopter at boot: "Only 0 items are supported"
            return
        if self.personality == "px4" and any(
                self._reading.get(k) and time.monotonic() - self._read_since.get(k, 0.0) < 5.0 for k in (0, 1, 2)):
            self._ack(partner, 1, mtype)  # PX4: "IGN MISSION_COUNT: Busy" while a download is still open (5 s)
            return
        t = self.transfer
        if t is not None and t.partner == partner and t.mission_type == mtype and t.count == msg.count:
            if t.expected == 0:
                self._request(t)  # our first request was lost: ask again
            return  # a duplicate of the COUNT that started this transfer
        if t is not None and t.partner != partner:
            self._ack(partner, 1, mtype)  # busy with another GCS
            return
        if msg.count > self._item_limit(mtype):
            self.transfer = None
            self._ack(partner, 4, mtype)
            return
        if msg.count == 0 and t is not None and t.mission_type == mtype and self.personality == "px4":
            self.transfer = None  # PX4 (recorded): a COUNT of 0 during an upload ends it, the old plan stays
            self._ack(partner, 0, mtype)
            return
        if msg.count == 0:
            self.transfer = None
            self._commit(mtype, [])
            self._ack(partner, 0, mtype)
            return
        self._last_done.pop(mtype, None)
        self.transfer = _Transfer(mtype, msg.count, partner)
        if self.personality == "ardupilot" and mtype == cmd.MISSION:
            # ArduCopter writes a mission upload into storage as it arrives: truncated at MISSION_COUNT, each
            # item replaced when it comes; a transfer that fails half way leaves half a new mission
            del self.plans[0][max(1, msg.count):]
        self._request(self.transfer)

    def _on_item(self, msg: Message) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        t = self.transfer
        if t is None or t.mission_type != mtype or t.partner != partner:
            done = self._last_done.get(mtype)
            if done is not None and done[1] == partner and msg.seq == done[0] - 1:
                self._ack(partner, 0, mtype)  # the GCS lost our final ACK and re-sent the last item
            return
        if msg.seq < t.expected:
            if self.personality == "ardupilot":
                self._ack(partner, 13, mtype)  # ArduCopter (recorded): INVALID_SEQUENCE, the upload goes on
            return  # a duplicate
        if msg.seq > t.expected:
            self._request(t)  # out of sequence: ask for the one we need
            return
        if self._item_fault(msg):
            return
        item = Item.decode(msg)
        code = self.faults.nack_items.get(msg.seq)
        if code is None:
            code = self._validate(item)
        if code:
            self.transfer = None
            self._ack(partner, code, mtype)
            return
        self._accept_item(t, item, msg.seq)

    def _item_fault(self, msg: Message) -> bool:
        """Whether an injected fault (``Faults``: drop, stall, reboot at an item) takes this item."""
        f = self.faults
        if f.drop_at_item is not None and msg.seq == f.drop_at_item:
            f.drop_at_item = None
            self.port.silent_until = time.monotonic() + f.drop_for
            self.events.append((self.sim_time, f"connection dropped at item {msg.seq}"))
            return True
        if f.stall_at_item is not None and msg.seq == f.stall_at_item:
            f.stall_at_item = None
            self.stalled_until = time.monotonic() + f.stall_for
            self._deferred.append(msg)  # handled when the stall is over, like a queued frame
            self.events.append((self.sim_time, f"stalled at item {msg.seq}"))
            return True
        if f.reboot_at_item is not None and msg.seq == f.reboot_at_item:
            f.reboot_at_item = None
            self.reboot()
            return True
        return False

    def _accept_item(self, t: _Transfer, item: Item, seq: int) -> None:
        """Keep a valid item, then ask for the next one or end the transfer."""
        t.items.append(item)
        if self.personality == "ardupilot" and t.mission_type == cmd.MISSION and seq > 0:
            self._write_through(item, seq)
        t.expected += 1
        t.retries = 0
        if t.expected < t.count:
            self._request(t)
            return
        self.transfer = None
        if self.personality == "ardupilot" and t.mission_type == cmd.FENCE and fence_bytes(t.items) > AP_FENCE_STORAGE:
            self._ack(t.partner, 1, t.mission_type)  # ArduCopter (recorded): "Fence exceeds storage size"
            return
        self._commit(t.mission_type, t.items)
        self._last_done[t.mission_type] = (t.count, t.partner)
        self._ack(t.partner, 0, t.mission_type)

    def _write_through(self, item: Item, seq: int) -> None:
        """ArduCopter writes each mission item into storage as it arrives (see ``_on_count``)."""
        kept = self._store(item, seq)
        plan = self.plans[0]
        if not plan:
            plan.append(home_item(*self.home))
        if seq < len(plan):
            plan[seq] = kept
        else:
            plan.append(kept)

    def _validate(self, item: Item) -> int:
        """0 when the vehicle accepts the item, else the MAV_MISSION_RESULT it answers."""
        if item.frame not in (0, 2, 3, 5, 6, 10, 11):
            return 2  # UNSUPPORTED_FRAME: both stacks fly global frames only
        if self.personality == "px4" and item.command == cmd.NAV_SPLINE_WAYPOINT:
            return 3  # PX4 has no spline waypoints
        polygon = (cmd.FENCE_POLY_IN, cmd.FENCE_POLY_OUT)
        if item.command in polygon and item.param1 < 3:
            return 6  # INVALID_PARAM1: a polygon needs >= 3 vertices
        if item.frame in (0, 3, 5, 6, 10, 11) and item.command in (16, 21, 22, 82, 5000, 5001, 5002, 5003,
                                                                     5004, 5100):
            if not (-900_000_000 <= item.x <= 900_000_000):
                return 10
            if not (-1_800_000_000 <= item.y <= 1_800_000_000):
                return 11
        return 0

    def _store(self, item: Item, seq: int) -> Item:
        """The item as this autopilot stores it at ``seq`` (what a download returns)."""
        return stored(item, self.personality, seq)

    def _commit(self, mtype: int, items: list[Item]) -> None:
        kept = [self._store(it, k) for k, it in enumerate(items)]
        if self.personality == "ardupilot" and mtype == cmd.MISSION and kept:
            kept[0] = home_item(*self.home)  # seq 0 is home, whatever was sent
        self.plans[mtype] = kept
        crc = 0
        for it in kept:
            crc = zlib.crc32(repr((it.command, it.frame, it.params, it.x, it.y, it.z)).encode(), crc)
        self.plan_ids[mtype] = crc if kept else 0
        if mtype == cmd.MISSION:
            self.current = 1 if self.personality == "ardupilot" else 0
            self.mission_finished = False
        self.events.append((self.sim_time, f"stored {len(kept)} items of type {mtype}"))

    def _on_request_list(self, msg: Message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in (0, 1, 2):
            return
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.personality == "ardupilot" and self.transfer is not None and self.transfer.mission_type == mtype:
            self._ack(partner, 14, mtype)  # ArduCopter: DENIED while an upload session of that type is open
            return
        n = len(self.plans[mtype])
        self._reading[mtype] = n > 0
        self._read_next[mtype] = 0
        self._read_since[mtype] = time.monotonic()
        self._send(MissionCount(msg.get_srcSystem(), msg.get_srcComponent(), n, mtype, self.plan_id(mtype)))

    def _on_request(self, msg: Message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if self.transfer is not None and self.transfer.mission_type == mtype:
            if self.personality == "ardupilot":  # DENIED while its upload session is open
                self._ack((msg.get_srcSystem(), msg.get_srcComponent()), 14, mtype)
            return  # a vehicle being uploaded to does not serve downloads of that type
        if self.personality == "px4" and not self._reading.get(mtype):
            return  # PX4 (recorded): an item request outside a download (no MISSION_REQUEST_LIST) goes unanswered
        plan = self.plans.get(mtype, [])
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.personality == "px4":
            # PX4: a request out of order (a duplicated one) aborts the download with ERROR; then it ignores
            # requests until a new MISSION_REQUEST_LIST
            expected = self._read_next.get(mtype, 0)
            if msg.seq not in (expected, expected - 1):  # the next one, or the last one again
                self._reading[mtype] = False
                self._ack(partner, 1, mtype)
                return
            self._read_next[mtype] = max(expected, msg.seq + 1)
            self._read_since[mtype] = time.monotonic()
        if not 0 <= msg.seq < len(plan):
            self._ack(partner, 13, mtype)
            return
        legacy = msg.get_type() == "MISSION_REQUEST"
        item = plan[msg.seq]
        if self.personality == "px4":
            # PX4 (recorded): the item whose seq is the mission's current one is marked current, in every plan
            # type; the float message carries the float frames
            item = replace(item, current=1 if msg.seq == self.current else 0)
            if legacy:
                item = replace(item, frame=cmd.FLOAT_TWIN.get(item.frame, item.frame))
        self._send(item.encode(partner, legacy, float32_degrees=self.personality == "ardupilot"))

    def _on_mission_ack(self, msg: Message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        self._reading[mtype] = False
        t = self.transfer
        if (self.personality == "px4" and msg.type == 3 and t is not None and t.mission_type == mtype
                and t.partner == (msg.get_srcSystem(), msg.get_srcComponent())):
            # a GCS that speaks only MISSION_ITEM_INT (MAVSDK) answers the legacy request UNSUPPORTED; PX4 then
            # asks again with MISSION_REQUEST_INT (inferred: MAVSDK uploads to PX4; not in the recording)
            self._int_mode = True
            self._request(t)

    def _on_clear(self, msg: Message) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        if self.personality == "ardupilot" and mtype == cmd.ALL:
            self._ack(partner, 3, mtype)  # ArduCopter 4.7 (recorded): MAV_MISSION_TYPE_ALL is UNSUPPORTED
            return
        if self.personality == "ardupilot" and self.mode == MISSION and self.armed and mtype == 0:
            self._ack(partner, 1, mtype)  # ArduPilot cannot clear a mission while flying it
            return
        for t in (0, 1, 2) if mtype == cmd.ALL else (mtype,):
            if t in self.plans:
                self._commit(t, [])
        self._ack(partner, 0, mtype)

    # ---------------------------------------------------------------------------------------
    # parameters: PX4 bit-copies integers into param_value, ArduPilot casts them (both as MAVSDK expects)

    def param(self, name: str) -> float:
        """A parameter's current value."""
        with self._lock:
            return self.param_values[name]

    def _param_field(self, name: str) -> float:
        value, ptype = self.param_values[name], self.param_types[name]
        if ptype == _REAL32 or self.personality == "ardupilot":
            return value
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])

    def _send_param(self, name: str) -> None:
        if self.faults.param_value_drop > 0:
            self.faults.param_value_drop -= 1
            self.events.append((self.sim_time, f"PARAM_VALUE {name} swallowed"))
            return
        names = list(self.param_values)
        self._send(mavlink2.MAVLink_param_value_message(
            name.encode("ascii"), self._param_field(name), self.param_types[name], len(names), names.index(name)))

    def _on_param_set(self, msg: Message) -> None:
        name = msg.param_id
        if name not in self.param_values:
            return  # both stacks ignore unknown parameters (the GCS times out)
        ptype = self.param_types[name]
        if msg.param_type != ptype and self.personality == "px4":
            return  # PX4 (recorded): a type mismatch is refused without an answer; ArduCopter takes the value
        if name not in self.faults.param_refuse:
            if ptype == _REAL32:
                value = float(struct.unpack("<f", struct.pack("<f", msg.param_value))[0])
            elif self.personality == "ardupilot":
                value = float(round(msg.param_value))
            else:
                value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
            lo, hi = _INT_RANGE.get(ptype, (-math.inf, math.inf))
            if lo <= value <= hi:
                self.param_values[name] = value
                self.events.append((self.sim_time, f"param {name} = {value:g}"))
        self._send_param(name)

    def _on_param_read(self, msg: Message) -> None:
        names = list(self.param_values)
        name = msg.param_id if msg.param_index < 0 else (
            names[msg.param_index] if msg.param_index < len(names) else "")
        if name in self.param_values:
            self._send_param(name)

    def _on_param_list(self, msg: Message) -> None:
        for name in self.param_values:
            self._send_param(name)

    def _on_set_current(self, msg: Message) -> None:
        self._set_current(msg.seq)

    def _set_current(self, seq: int) -> bool:
        plan = self.plans[0]
        if not 0 <= seq < max(1, len(plan)):
            return False
        if self.personality == "ardupilot":  # ArduCopter (recorded): a DO item makes the next nav item current
            while seq < len(plan) - 1 and plan[seq].command not in cmd.NAV_COMMANDS:
                seq += 1
        self.current = seq
        self.mission_finished = False
        self.hold_until = None
        self._nav_phase = ""
        self._leg_start = None
        self._send_mission_current()
        return True

    def _transfer_timeout(self, now: float) -> None:
        t = self.transfer
        if t is None or now - t.last_activity < self.item_timeout:
            return
        t.retries += 1
        if t.retries > self.item_retries:
            self.transfer = None  # give up; the old plan stays (ArduPilot's mission: what was written so far)
            self.events.append((self.sim_time, f"upload of type {t.mission_type} timed out at item {t.expected}"))
            if self.personality == "ardupilot":
                self._ack(t.partner, 15, t.mission_type)  # ArduCopter: an unsolicited CANCELLED at its timeout
            return
        self._request(t)

    # ---------------------------------------------------------------------------------------
    # commands

    def _command_ack(self, msg: Message, result: int) -> None:
        self._send(mavlink2.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _mode_from(self, p1: float, p2: float, p3: float) -> tuple[str, int] | None:
        """(flight behaviour, custom_mode reported) of a DO_SET_MODE, None for a mode the stack lacks."""
        if self.personality == "px4":
            main, sub = int(p2), int(p3)
            if main == 6:
                return OFFBOARD, 6 << 16
            for name, (m, s) in _PX4_MODES.items():
                if main == m and sub == s:
                    return name, (m << 16) | (s << 24)
            if (main, sub) in _PX4_OTHER_MODES:
                return HOLD, (main << 16) | (sub << 24)
            return None
        number = int(p2)
        for name, n in _APM_MODES.items():
            if number == n:
                return name, n
        if number in _APM_OTHER_MODES:
            return HOLD, number
        return None

    def _arming_refusal(self) -> tuple[int, str] | None:
        """(MAV_RESULT, STATUSTEXT) when arming is refused now, as each stack answers (recorded)."""
        if self.personality == "ardupilot":
            if not self.booted:
                return 4, "Arm: System not initialised"
            if not self.ready:
                return 4, "Arm: Need Position Estimate"
            if self.mode in (RTL, LAND):
                return 4, f"Arm: {self.mode.upper()} mode not armable"
            return None
        if not self.ready or self.mode in (RTL, LAND):
            return 1, ""  # PX4 v1.16: TEMPORARILY_REJECTED
        return None

    def _statustext(self, text: str, severity: int = 2) -> None:
        self._send(mavlink2.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    @property
    def ready(self) -> bool:
        """It has a position estimate (GPS fix and EKF) and a home: ``ready_time`` simulated seconds after boot."""
        return self.booted and self.sim_time - self._boot_sim >= self.ready_time

    def _on_command(self, msg: Message) -> None:
        """COMMAND_LONG: the handler of its command (``_command_handlers``), else UNSUPPORTED."""
        self._command_handlers.get(msg.command, self._cmd_unsupported)(msg)

    @property
    def _command_handlers(self) -> dict[int, Callable[[Message], None]]:
        return {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink2.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink2.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink2.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mavlink2.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_return,
            mavlink2.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_message_interval,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink2.MAV_CMD_GET_HOME_POSITION: self._cmd_home,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_version,
        }

    def _cmd_unsupported(self, msg: Message) -> None:
        self._command_ack(msg, _UNSUPPORTED)

    def _cmd_arm_disarm(self, msg: Message) -> None:
        if msg.param1 >= 0.5:
            self._cmd_arm(msg)
        elif self.position[2] > 0.1 and int(msg.param2) != 21196:
            self._command_ack(msg, _DENIED)  # both stacks refuse to disarm in the air (21196: force)
        else:
            self.armed = False
            self.position[2], self.velocity = 0.0, np.zeros(3)  # on the ground: at rest on it
            self.landed = True
            self.events.append((self.sim_time, "disarmed"))
            self._command_ack(msg, _ACCEPTED)

    def _cmd_arm(self, msg: Message) -> None:
        refusal = self._arming_refusal()
        if refusal is not None:
            code, text = refusal
            self._command_ack(msg, code)
            if text:
                self._statustext(text)
            return
        self.armed = True
        self.events.append((self.sim_time, "armed"))
        self._command_ack(msg, _ACCEPTED)

    def _cmd_set_mode(self, msg: Message) -> None:
        found = self._mode_from(msg.param1, msg.param2, msg.param3)
        if found is None:
            # recorded: ArduCopter answers an unknown mode FAILED; PX4 accepts it and stays where it is
            self._command_ack(msg, 4 if self.personality == "ardupilot" else _ACCEPTED)
            return
        mode, custom = found
        if mode == OFFBOARD and self.personality == "px4" and self.armed \
                and not self._setpoint_stream_ok(need=1.0):
            self._command_ack(msg, _DENIED)  # PX4: in the air the setpoint stream must run before the switch
            return
        self._enter_mode(mode)
        self.custom_mode = custom
        self._command_ack(msg, _ACCEPTED)

    def _cmd_mission_start(self, msg: Message) -> None:
        if not self.armed or not self.plans[0]:
            self._command_ack(msg, _DENIED)
            return
        if self.personality == "ardupilot" and self.mode == MISSION and not self.mission_finished:
            if not self._started:  # in AUTO on the ground: this starts the mission it holds
                self._started = True
                self._set_current(1)
            self._command_ack(msg, _ACCEPTED)  # ArduCopter: start_or_resume only when not running
            return
        self._started = True
        first = int(msg.param1) if msg.param1 >= 1 or self.personality == "px4" else 1
        self._set_current(max(first, 1 if self.personality == "ardupilot" else 0))
        self._enter_mode(MISSION)
        self._command_ack(msg, _ACCEPTED)

    def _cmd_set_mission_current(self, msg: Message) -> None:
        if self.personality == "px4":
            self._command_ack(msg, _UNSUPPORTED)  # PX4 v1.16 (recorded): UNSUPPORTED; MISSION_SET_CURRENT works
            return
        seq = int(msg.param1)
        if not 0 <= seq < max(1, len(self.plans[0])):
            self._command_ack(msg, _DENIED)
            return
        self._command_ack(msg, _ACCEPTED)  # the answer first, then the MISSION_CURRENT (recorded)
        self._set_current(seq)

    def _cmd_takeoff(self, msg: Message) -> None:
        # ArduCopter 4.7 in GUIDED, armed: climbs to param7 m above home (and stays on the ground on
        # position targets alone); elsewhere refused. PX4 takes off by its own modes: UNSUPPORTED
        if self.personality != "ardupilot":
            self._command_ack(msg, _UNSUPPORTED)
            return
        if not (self.armed and self.mode == OFFBOARD and self.landed):
            self._command_ack(msg, 4)
            return
        self._guided_takeoff = max(float(msg.param7), 0.5)
        self.landed = False
        self._leg_start = self.position.copy()
        self._phase_since = self.sim_time
        self._command_ack(msg, _ACCEPTED)

    def _cmd_return(self, msg: Message) -> None:
        self._enter_mode(RTL)
        self._command_ack(msg, _ACCEPTED)

    def _cmd_land(self, msg: Message) -> None:
        self._enter_mode(LAND)
        self._command_ack(msg, _ACCEPTED)

    def _cmd_message_interval(self, msg: Message) -> None:
        msg_id, interval_us = int(msg.param1), msg.param2
        if interval_us < 0:
            self.streams.pop(msg_id, None)
        else:
            self.streams[msg_id] = max(interval_us / 1e6, 0.02) if interval_us > 0 else {33: 0.1}.get(msg_id, 1.0)
        self._command_ack(msg, _ACCEPTED)

    def _cmd_request_message(self, msg: Message) -> None:
        wanted = int(msg.param1)
        if wanted == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            self._cmd_home(msg)
        elif wanted == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._cmd_version(msg)
        else:
            self._command_ack(msg, _UNSUPPORTED)

    def _cmd_home(self, msg: Message) -> None:
        self._command_ack(msg, _ACCEPTED)  # both real stacks answer with their home once they have one
        if self.ready:
            self._send_home()

    def _cmd_version(self, msg: Message) -> None:
        self._command_ack(msg, _ACCEPTED)
        self._send_autopilot_version()

    def _send_home(self) -> None:
        lat, lon, alt = self.home
        self._send(mavlink2.MAVLink_home_position_message(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))

    def _send_autopilot_version(self) -> None:
        caps = (mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        self._send(mavlink2.MAVLink_autopilot_version_message(
            caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.system_id, [0] * 18))

    def _enter_mode(self, mode: str) -> None:
        self.custom_mode = None
        self._guided_takeoff = None
        if mode != self.mode:
            self.events.append((self.sim_time, f"mode {mode}"))
        self.mode = mode
        self._nav_phase = ""
        self._wpnav = SCurveChain()
        self.hold_until = None
        self._leg_start = None
        if mode == HOLD:
            self.hold_position = self.position.copy()

    # ---------------------------------------------------------------------------------------
    # setpoints (trajectory mode)

    def _setpoint_stream_ok(self, need: float) -> bool:
        """Setpoints are arriving now (>= 2 Hz) and have been for ``need`` simulated seconds."""
        times = [t for t in self._setpoint_times if t >= self.sim_time - max(need, 0.5) - 0.5]
        if not times or self.sim_time - times[-1] > 0.5:
            return False
        return times[-1] - times[0] >= need - 1e-6

    def _note_setpoint(self, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, stamp_ms: int) -> None:
        """Keep a setpoint; one with a time stamp is also queued on the sender's clock.

        A real autopilot runs its loop in real time and takes each setpoint the moment it arrives. This
        loop catches up on a stalled thread in one pass, so it places each setpoint where it belongs on
        the sender's clock instead (time_boot_ms, here the GCS's trajectory time): the clock's offset is
        the least-delayed receipt - stamp over the last seconds, and each physics step flies the setpoints
        around its own moment. Stamp 0 (a sender without a clock, or the GCS's lead-in) is taken on receipt.
        """
        now = self.sim_now()
        self.setpoint = (pos, vel, acc)
        stamp = stamp_ms / 1000.0
        self.setpoint_log.append((now, stamp))
        self._last_setpoint = now
        self._setpoint_times.append(now)
        if len(self._setpoint_times) > 200:
            del self._setpoint_times[:100]
        if stamp_ms <= 0:
            return
        if self._timed and stamp < self._timed[-1][0] - 2.0:  # the sender's clock restarted
            self._timed.clear()
            self._offsets.clear()
        bisect.insort(self._timed, (stamp, pos, vel, acc), key=lambda e: e[0])
        self._offsets.append((now, now - stamp))
        while self._offsets and self._offsets[0][0] < now - 3.0:
            del self._offsets[0]
        self.setpoint_offset = min(d for _, d in self._offsets)

    def sim_now(self) -> float:
        """The simulated time of this very moment: sim_time plus the wall time since it was current.

        Messages are taken at this time, not at sim_time, even when the physics has a stall of this
        thread still to catch up on: what arrives now arrives at the simulated now.
        """
        if self._sim_wall is None:
            return self.sim_time
        return self.sim_time + (time.monotonic() - self._sim_wall) * self.speedup

    def _setpoint_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The target (position, velocity, acceleration) at simulated time ``t``.

        Timed setpoints: interpolated between the two around ``t`` on the sender's clock, else predicted
        from the nearest one (up to 1 s); untimed: the latest one, predicted from its receipt.
        """
        timed = self._timed
        if timed and self.setpoint_offset is not None:
            tau = t - self.setpoint_offset
            while len(timed) > 2 and timed[1][0] < tau - 1.0:
                del timed[0]
            k = bisect.bisect_right(timed, tau, key=lambda e: e[0])
            if 0 < k < len(timed) and timed[k][0] - timed[k - 1][0] <= 0.5:
                (ta, pa, va, aa), (tb, pb, vb, ab) = timed[k - 1], timed[k]
                w = (tau - ta) / max(tb - ta, 1e-9)
                return pa + w * (pb - pa), va + w * (vb - va), aa + w * (ab - aa)
            stamp, pos, vel, acc = timed[k - 1] if k > 0 else timed[0]
            age = float(np.clip(tau - stamp, -1.0, 1.0))
        else:
            assert self.setpoint is not None
            pos, vel, acc = self.setpoint
            age = min(t - self._last_setpoint, 1.0)
        return pos + vel * age + 0.5 * acc * age * age, vel + acc * age, acc

    def _on_setpoint_local(self, msg: Message) -> None:
        if self.personality != "px4" or msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
            return
        pos = np.array([msg.y, msg.x, -msg.z])  # NED -> ENU
        self._note_setpoint(pos, *self._feed_forward(msg), msg.time_boot_ms)

    def _on_setpoint_global(self, msg: Message) -> None:
        if msg.coordinate_frame not in (mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 6):
            return
        e, n, _ = self.frame.to_local(msg.lat_int / 1e7, msg.lon_int / 1e7, self.home[2] + msg.alt)
        pos = np.array([e, n, msg.alt])
        self._note_setpoint(pos, *self._feed_forward(msg), msg.time_boot_ms)

    @staticmethod
    def _feed_forward(msg: Message) -> tuple[np.ndarray, np.ndarray]:
        """Velocity and acceleration of a setpoint (NED -> ENU), zero where the type mask ignores them."""
        vel = np.array([msg.vy, msg.vx, -msg.vz]) if not msg.type_mask & 0b111000 else np.zeros(3)
        acc = np.array([msg.afy, msg.afx, -msg.afz]) if not msg.type_mask & 0b111000000 else np.zeros(3)
        return vel, acc

    # ---------------------------------------------------------------------------------------
    # flight

    def _move_towards(self, target: np.ndarray, h: float) -> float:
        """Fly to ``target`` and stop there (hold, return, a landing's approach); the distance left."""
        if self._leg_start is None:
            self._leg_start = self.position.copy()
        return follow_leg(self.body, self._leg_start, target, 0.0, self.navigation(), self.params.max_speed, h)

    def _hover(self, h: float) -> None:
        """Brake to a stop where the vehicle is (what both stacks do when their navigation has nothing to fly)."""
        nav = self.navigation()
        self.body.fly(np.zeros(3), h, nav.accel, nav.accel_z, nav.jerk)

    def _step(self, h: float) -> None:
        if not self.armed:
            self.body.rest()
            return
        if self.mode == MISSION:
            self._step_mission(h)
        elif self.mode == OFFBOARD:
            self._step_offboard(h)
        elif self.mode == RTL:
            self._step_return(h)
        elif self.mode == LAND:
            self._step_land(h)
        elif self.landed:
            self.body.rest()
        elif self._leg_start is None and float(np.linalg.norm(self.velocity)) > 0.3:
            self._hover(h)  # both stacks' hold brakes to a stop first, then holds where it stopped
            self.hold_position = self.position.copy()
        else:
            self._move_towards(self.hold_position, h)

    def _local_of(self, item: Item) -> np.ndarray:
        z = item.z - self.home[2] if item.frame in (0, 5) else item.z
        e, n, _ = self.frame.to_local(item.x / 1e7, item.y / 1e7, self.home[2] + z)
        return np.array([e, n, z])

    def _reached(self, seq: int) -> None:
        self._send(mavlink2.MAVLink_mission_item_reached_message(seq))
        self.events.append((self.sim_time, f"reached {seq}"))

    def _advance_item(self, leg_end: np.ndarray | None = None) -> None:
        """On to the next item; ``leg_end``: where the next leg starts (the waypoint just passed)."""
        self._reached(self.current)
        self.current += 1
        self._nav_phase = ""
        self.hold_until = None
        self._leg_start = leg_end.copy() if leg_end is not None else None
        self._phase_since = self.sim_time
        self._send_mission_current()

    def _next_nav(self) -> Item | None:
        """The nav item after the current one (DO items skipped)."""
        for it in self.plans[0][self.current + 1:]:
            if it.command in cmd.NAV_COMMANDS:
                return it
        return None

    def _next_nav_stops(self) -> bool:
        """Whether the vehicle must stop at the current waypoint (hold, or the next nav item lands)."""
        nxt = self._next_nav()
        return nxt is None or nxt.command not in (cmd.NAV_WAYPOINT, cmd.NAV_SPLINE_WAYPOINT)

    def _step_mission(self, h: float) -> None:
        plan = self.plans[0]
        if self.current >= len(plan):
            self.mission_finished = True
            if self.landed:
                self.armed = False
                self.body.rest()
                self._enter_mode(HOLD)
            else:
                self._hover(h)
            return
        item = plan[self.current]
        c = item.command
        if self.personality == "ardupilot" and self.current == 0:
            self.current = 1
            return
        if self.personality == "ardupilot" and self.landed and not self._started:
            return  # ArduCopter in AUTO on the ground waits for MAV_CMD_MISSION_START
        if c == cmd.DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.cruise_speed = float(item.param2)
            self._advance_item(self._leg_start)
        elif c == cmd.NAV_TAKEOFF:
            self._take_off(item, h)
        elif c in (cmd.NAV_WAYPOINT, cmd.NAV_SPLINE_WAYPOINT):
            self._waypoint(item, h)
        elif c == cmd.NAV_LAND:
            self._land_at(self._local_of(item), h, advance=True)
        elif c == cmd.NAV_RETURN_TO_LAUNCH:
            self._land_at(np.zeros(3), h, advance=True)
        elif c == cmd.NAV_LOITER_TIME:
            if self.hold_until is None:
                self.hold_until = self.sim_time + float(item.param1)
            self._hover(h)
            if self.sim_time >= self.hold_until:
                self._advance_item()
        else:
            self._advance_item()  # not understood: skipped, as both stacks do

    def _take_off(self, item: Item, h: float) -> None:
        """Straight up to the item's height: ArduCopter at WPNAV_SPEED_UP, PX4 at MPC_TKO_SPEED ramped in."""
        if self.landed or self._leg_start is None:
            self.landed = False
            self._leg_start = self.position.copy()
            self._phase_since = self.sim_time
        nav = self.navigation()
        climb = nav.takeoff_speed
        if nav.takeoff_ramp > 0:
            climb *= min(1.0, max(0.05, (self.sim_time - self._phase_since) / nav.takeoff_ramp))
        target = np.array([self._leg_start[0], self._leg_start[1], item.z])
        left = follow_leg(self.body, self._leg_start, target, 0.0, replace(nav, speed_up=climb),
                          self.params.max_speed, h)
        if left < 0.1:
            if self.personality == "ardupilot" and self.hold_until is None:
                self.hold_until = self.sim_time + ARDUCOPTER_SETTLE
            if self.personality == "px4" or self.sim_time >= (self.hold_until or 0.0):
                self._advance_item(target)

    def _waypoint(self, item: Item, h: float) -> None:
        """PX4: along the leg, through the waypoint once inside its acceptance radius at the turn's speed."""
        if self.personality == "ardupilot":
            self._waypoint_scurve(item, h)
            return
        target = self._local_of(item)
        hold = float(item.param1)
        if self.hold_until is not None:
            self._hover(h)
            if self.sim_time >= self.hold_until:
                self._advance_item(target)
            return
        if self._leg_start is None:
            self._leg_start = self.position.copy()
        nav = self.navigation()
        nxt = self._next_nav()
        stop = hold > 0 or self._next_nav_stops() or nxt is None
        v_end = 0.0
        u_in = target - self._leg_start
        n_in = float(np.linalg.norm(u_in))
        cap = self.params.max_speed
        if not stop and nxt is not None:
            u_out = self._local_of(nxt) - target
            n_out = float(np.linalg.norm(u_out))
            if n_in > 1e-6 and n_out > 1e-6:
                v_end = nav.corner_speed(u_in / n_in, u_out / n_out, cap)
        left = follow_leg(self.body, self._leg_start, target, v_end, nav, cap, h)
        if stop:
            if float(np.linalg.norm(target - self.position)) < 0.3 and float(np.linalg.norm(self.velocity)) < 0.3:
                self.hold_until = self.sim_time + hold
                if hold <= 0:
                    self._advance_item(target)
            return
        radius = float(item.param2) if item.param2 > 0 else nav.radius
        if left <= radius:
            self._advance_item(target)

    def _waypoint_scurve(self, item: Item, h: float) -> None:
        """ArduCopter: the item's leg on the S-curve chain (``SCurveChain``), tracked by the position
        controller; a hold starts when a stop's S-curve has run out."""
        target = self._local_of(item)
        hold = float(item.param1)
        chain = self._wpnav
        if self.hold_until is not None:
            self._hover(h)
            if self.sim_time >= self.hold_until:
                self._advance_item(target)
            return
        nav = self.navigation()
        if self._nav_phase != "leg":
            self._nav_phase = "leg"
            chain.set_destination(self.position.copy(), target, nav, self.params.max_speed)
            nxt = self._next_nav()
            if hold <= 0 and nxt is not None and not self._next_nav_stops():
                chain.set_next(self._local_of(nxt), nav, self.params.max_speed)
        p, v, a = chain.step(h, nav.radius)
        self.body.p, self.body.v, self.body.a = p, v, a
        if not chain.reached:
            return
        if chain.next is None and hold > 0:  # a stop with a hold: it starts once the vehicle is there
            self.hold_until = self.sim_time + hold + ARDUCOPTER_HOLD_SETTLE
            return
        self._advance_item(target)

    def _land_at(self, ground: np.ndarray, h: float, advance: bool) -> None:
        """Land at ``ground`` (ENU, z ignored): ArduCopter flies there first, then descends; PX4 descends
        while it closes on it, after first flying there at its height when it is farther than its acceptance
        radius (navigator's MOVE_TO_LAND work item, ``Mission::do_need_move_to_land``). The descent rate is the
        stack's for the height (``Navigation.descent_rate``)."""
        nav = self.navigation()
        height = float(self.position[2])
        off = float(np.linalg.norm(self.position[:2] - ground[:2]))
        if self._nav_phase != "descend":
            far = (off > 0.2 or float(np.linalg.norm(self.velocity)) > 0.3) if self.personality == "ardupilot" \
                else off > nav.radius
            if far:
                self._move_towards(np.array([ground[0], ground[1], height]), h)
                return
            self._nav_phase = "descend"
        to = ground[:2] - self.position[:2]
        speed = min(nav.speed, math.sqrt(2 * nav.accel * off) if off > 0 else 0.0)
        v_want = np.zeros(3)
        if off > 1e-3:
            v_want[:2] = to / off * speed
        v_want[2] = -nav.descent_rate(height)
        self.body.fly(v_want, h, nav.accel, nav.accel_z, nav.jerk)
        if self.position[2] <= 0.0:
            self.position[2] = 0.0
            self.body.rest()
            self.landed = True
            if advance and self.mode == MISSION:
                self._touchdown_in_mission()
            else:
                self.armed = False
                self._enter_mode(HOLD)

    def _touchdown_in_mission(self) -> None:
        """Landed by the mission's NAV_LAND / RTL: disarmed, still in the mission mode (both stacks, recorded).

        PX4 reports the landing item reached and keeps it current; ArduCopter reports nothing for it and
        resets its mission (item 1 current again).
        """
        if self.personality == "px4":
            self._reached(self.current)
        else:
            self.current = 1
        self.mission_finished = True
        self.armed = False
        self._started = False
        self.events.append((self.sim_time, "landed: disarmed"))
        self._send_mission_current()

    def _step_return(self, h: float) -> None:
        self._land_at(np.zeros(3), h, advance=False)

    def _step_land(self, h: float) -> None:
        self._land_at(np.array([self.position[0], self.position[1], 0.0]), h, advance=False)

    def _step_offboard(self, h: float) -> None:
        """GUIDED / OFFBOARD: the position controller on the setpoint stream (feed-forward velocity plus the
        position error times the stack's gain), within its acceleration and jerk limits: that is its lag."""
        if self._guided_takeoff is not None:
            if self._last_setpoint <= self._phase_since:  # no position target since the take-off command
                nav = self.navigation()
                assert self._leg_start is not None
                top = np.array([self._leg_start[0], self._leg_start[1], self._guided_takeoff])
                follow_leg(self.body, self._leg_start, top, 0.0, replace(nav, speed_up=nav.takeoff_speed),
                           self.params.max_speed, h)
                return
            self._guided_takeoff = None
        timeout = self.param("COM_OF_LOSS_T" if self.personality == "px4" else "GUID_TIMEOUT")
        if self.setpoint is None or self.sim_time - self._last_setpoint > timeout:
            if self.personality == "px4":  # PX4 leaves offboard (COM_OBL_RC_ACT-like failsafe: hold)
                self.events.append((self.sim_time, "setpoint stream lost: hold"))
                self._enter_mode(HOLD)
            elif not self.landed:  # ArduCopter GUIDED stops and holds where it is
                self._hover(h)
            return
        nav = self.navigation()
        target, v_target, a_target = self._setpoint_at(self.sim_time)
        if self.personality == "px4" and self.params.drag > 0:
            if self.landed:
                self._vel_int = np.zeros(3)  # PX4 resets its integrators on the ground
            self._vel_int = px4_offboard_step(self.body, self._vel_int, target, v_target, a_target, self.param_values,
                                              self.params.drag, h)
            self._ground_contact(target)
            return
        v_cmd = v_target + nav.position_gain * (target - self.position)
        speed = float(np.linalg.norm(v_cmd))
        if speed > self.params.max_speed:
            v_cmd *= self.params.max_speed / speed
        self.body.fly(v_cmd, h, nav.accel * OFFBOARD_ACCEL_ROOM, nav.accel_z * OFFBOARD_ACCEL_ROOM, nav.offboard_jerk)
        self._ground_contact(target)

    def _ground_contact(self, target: np.ndarray) -> None:
        # ground contact: below 0, or within 5 cm of it with the target on the ground (a land detector)
        if self.position[2] <= 0.0 or (self.position[2] < 0.05 and target[2] <= 0.05 and self.velocity[2] <= 0.0):
            self.position[2] = 0.0
            self.velocity[2] = 0.0
            self.body.a[2] = 0.0
            self.landed = float(np.linalg.norm(self.velocity[:2])) < 0.2
        else:
            self.landed = False


SPEED_HELD = {"px4": 0.90, "ardupilot": 1.0}  # see FlightParams.speed_held
GRAVITY = 9.80665
ATTITUDE_LAG = 0.1  # s: the acceleration a multicopter achieves follows the commanded one this late (its tilt)


def px4_offboard_step(body: Body, vel_int: np.ndarray, pos_sp: np.ndarray, vel_sp_ff: np.ndarray,
                      acc_ff: np.ndarray, p: Mapping[str, float], drag: float, h: float) -> np.ndarray:
    """One step of PX4 v1.16's multicopter position control (PositionControl.cpp) on an airframe with linear
    drag, as its SIH simulates it; returns the velocity integral.

    velocity setpoint = feed-forward + MPC_XY_P / MPC_Z_P x position error (horizontally at most MPC_XY_VEL_MAX);
    acceleration setpoint = feed-forward + MPC_*_VEL_P_ACC x velocity error + the integral of MPC_*_VEL_I_ACC x
    it, horizontally within MPC_TILTMAX_AIR; the body's acceleration follows it (``ATTITUDE_LAG``) minus the drag.
    """
    gain = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
    vel_sp = vel_sp_ff + gain * (pos_sp - body.p)
    xy = float(np.hypot(vel_sp[0], vel_sp[1]))
    if xy > p["MPC_XY_VEL_MAX"]:
        vel_sp[:2] *= p["MPC_XY_VEL_MAX"] / xy
    vel_sp[2] = float(np.clip(vel_sp[2], -p["MPC_Z_VEL_MAX_DN"], p["MPC_Z_VEL_MAX_UP"]))
    err = vel_sp - body.v
    kp = np.array([p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]])
    ki = np.array([p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]])
    acc_sp = acc_ff + kp * err + vel_int
    tilt = GRAVITY * math.tan(math.radians(p["MPC_TILTMAX_AIR"]))
    horiz = float(np.hypot(acc_sp[0], acc_sp[1]))
    if horiz > tilt:  # saturated: PX4 stops integrating horizontally (its anti-windup)
        acc_sp[:2] *= tilt / horiz
    else:
        vel_int = vel_int + np.array([1.0, 1.0, 0.0]) * ki * err * h
    vel_int[2] = float(np.clip(vel_int[2] + ki[2] * err[2] * h, -GRAVITY, GRAVITY))
    body.a = body.a + (acc_sp - body.a) * min(1.0, h / ATTITUDE_LAG)
    body.v = body.v + (body.a - drag * body.v) * h
    body.p = body.p + body.v * h
    return vel_int
# ArduCopter: a stop is reached when its SCurve has run out, about a second after the vehicle is there
# (the tail of a raised-cosine jerk; city flight on 4.7.0-dev SITL: 5.7 s at a 5 s hold)
ARDUCOPTER_SETTLE = 0.2
OFFBOARD_ACCEL_ROOM = 2.0  # the position controller's acceleration limit over the waypoint navigation's
ARDUCOPTER_HOLD_SETTLE = 0.4
