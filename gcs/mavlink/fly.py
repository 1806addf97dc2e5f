"""Flying: start uploaded missions, or fly the time-scaled trajectories directly (trajectory mode).

Trajectory mode keeps the plan's timing exactly (the mission items leave it to the autopilot's speed
controller): the GCS streams position + velocity setpoints sampled from each UAV's trajectory at
``rate_hz`` -- PX4 OFFBOARD with SET_POSITION_TARGET_LOCAL_NED (the stream started before the mode
switch, as PX4 requires), ArduPilot GUIDED with SET_POSITION_TARGET_GLOBAL_INT -- all vehicles on
one shared clock. A watchdog per vehicle switches it to hold (or RTL) when its stream or its link
stalls; the autopilot's own offboard-loss failsafe is the second line. ``TrajectoryFlight`` is the flight
(phases per vehicle, ``abort``, ``splice``); ``fly_trajectories`` the one-call form of it.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.builder import MISSION_HEADROOM, navigation_parameters
from gcs.mavlink.geodesy import LocalFrame, to_e7
from gcs.mavlink.items import Autopilot
from gcs.mavlink.protocol import FailureKind, LinkTiming, MissionClient, MissionProtocolError, float32
from gcs.mavlink.transport import Message, Transport, mavlink2, open_transport
from gcs.mavlink.upload import VehicleLink
from planner.model import Mission, Plan, Trajectory, UavPlan

log = logging.getLogger(__name__)

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
# (param2, param3) of MAV_CMD_DO_SET_MODE per autopilot and mode. ArduCopter's hold is BRAKE (17), not LOITER
# (5): LOITER follows the pilot's throttle, and with none (a GCS-flown fleet; ArduCopter 4.7.0-dev SITL) it
# sank to the ground (docs/mavlink.md).
MODES: dict[str, dict[str, tuple[float, float]]] = {
    "px4": {"mission": (4, 4), "hold": (4, 3), "rtl": (4, 5), "offboard": (6, 0), "land": (4, 6)},
    "ardupilot": {"mission": (3, 0), "hold": (17, 0), "rtl": (6, 0), "offboard": (4, 0), "land": (9, 0),
                  "guided": (4, 0)},
}
# position, velocity and acceleration feed-forward; yaw and yaw rate ignored (POSITION_TARGET_TYPEMASK)
TYPE_MASK_POS_VEL_ACC = 0b0000_1100_0000_0000


def _refused(what: str, result: int) -> MissionProtocolError:
    return MissionProtocolError(FailureKind.NACK, f"vehicle refused to {what} (MAV_RESULT {result})", result)


def set_mode(client: MissionClient, autopilot: Autopilot, mode: str, urgent: bool = False) -> None:
    """MAV_CMD_DO_SET_MODE; ``urgent``: one short try (a failsafe must not wait out a dead link)."""
    main, sub = MODES[autopilot][mode]
    result = client.command(mavlink2.MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                            timeout=0.5 if urgent else None, retries=1 if urgent else None)
    if result != 0:
        raise _refused(f"set mode {mode}", result)


def arm(client: MissionClient, on: bool = True) -> None:
    result = client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0)
    if result != 0:
        raise _refused("arm" if on else "disarm", result)


def start_mission(client: MissionClient, autopilot: Autopilot) -> None:
    """Arm and start the uploaded mission the way each stack wants it.

    ArduCopter (seen on a real one): arm in GUIDED, switch to AUTO, then MAV_CMD_MISSION_START with
    param1 = param2 = 0 (4.7.0-dev denies any first / last item other than 0 with MAV_RESULT_DENIED, and
    then disarms on the ground); a repeated MISSION_START while its mission runs is accepted and ignored.
    PX4: current item 0, arm, then AUTO.MISSION, which starts the mission. No MISSION_START: PX4 jumps
    to its param1 item on every one it receives, so a retry after a lost ACK would restart the
    mission from the first item in mid-air.
    """
    if autopilot == "ardupilot":
        set_mode(client, autopilot, "guided")
        arm(client)
        set_mode(client, autopilot, "mission")
        result = client.command(mavlink2.MAV_CMD_MISSION_START, 0, 0)
        if result != 0:
            raise _refused("start the mission", result)
    else:
        _set_current_px4(client, 0)
        arm(client)
        set_mode(client, autopilot, "mission")


def _set_current_px4(client: MissionClient, seq: int) -> None:
    """Current item ``seq`` on PX4: MAV_CMD_DO_SET_MISSION_CURRENT, or (v1.16.0 answers that command
    MAV_RESULT_UNSUPPORTED) the mission protocol's MISSION_SET_CURRENT, confirmed by MISSION_CURRENT."""
    try:
        client.set_current(seq)
        return
    except MissionProtocolError as exc:
        if exc.code != 3:  # MAV_RESULT_UNSUPPORTED
            raise
    for _ in range(1 + client.timing.retries):
        client.transport.send(mavlink2.MAVLink_mission_set_current_message(
            client.target_system, client.target_component, seq))
        deadline = time.monotonic() + client.timing.timeout
        while (msg := client.next_message(frozenset({"MISSION_CURRENT"}),
                                          max(0.0, deadline - time.monotonic()))) is not None:
            if msg.seq == seq:
                return
    raise MissionProtocolError(FailureKind.TIMEOUT, f"vehicle did not confirm current item {seq}")


def set_navigation(client: MissionClient, mission: Mission, uav: str, autopilot: Autopilot,
                   headroom: float = MISSION_HEADROOM, drag: float = 0.0) -> list[str]:
    """Set (and confirm by PARAM_VALUE) the waypoint-navigation parameters the mission's timing was built
    for (``builder.navigation_parameters``); returns what was done, for the operator.

    A parameter the vehicle does not answer for within a second (a mock, another firmware) is left as it
    is and said so; one it answers for but keeps at another value raises (``FailureKind.REFUSED``): its
    flight would not keep the plan's clock.
    """
    own = next((u for u in mission.fleet if u.id == uav), None)
    if own is None:
        return []
    wanted = navigation_parameters(own, autopilot, headroom, drag)
    # short waits (a vehicle without these parameters costs seconds, not minutes), but the link's retries: on
    # a lossy link (10 %) one retry lost a set and its answer for about one flight in three (12 parameters)
    probe = MissionClient(client.transport, client.target_system, client.target_component,
                          LinkTiming(timeout=0.5, retries=max(client.timing.retries, 3)), client.cancel)
    bytewise = autopilot == "px4"
    done: list[str] = []
    kept: dict[str, float] = {}
    silent = 0
    for name, (value, ptype) in wanted.items():
        if silent >= 2:  # two unanswered after all retries: a vehicle without these parameters, not a lost message
            done.append(f"{name} not set: the vehicle has no navigation parameters of this stack")
            continue
        try:
            done.append(f"{name} = {probe.set_param(name, value, ptype, bytewise):g}")
            kept[name] = value
            silent = 0
        except MissionProtocolError as exc:
            if exc.kind is not FailureKind.TIMEOUT:
                raise
            silent += 1
            done.append(f"{name} not set: the vehicle does not answer for it")  # a mock, another firmware
    # PX4 v1.16.0 confirms a value and may clamp it a moment later (MPC_Z_V_AUTO_UP to MPC_Z_VEL_MAX_UP,
    # "constrained by max speed"): read every one back once it is all set
    for name, value in kept.items():
        got, _ = probe.read_param(name, bytewise)
        if got != float32(value):
            raise MissionProtocolError(FailureKind.REFUSED, f"vehicle changed {name} to {got:g} after confirming "
                                                            f"{float32(value):g}")
    return done


def start_fleet_missions(plan: Plan, mission: Mission, vehicles: Mapping[str, VehicleLink],
                         time_scale: float = 1.0, timeout: float = 15.0, navigation: bool = True,
                         notes: dict[str, list[str]] | None = None) -> dict[str, str | None]:
    """Start every vehicle's uploaded mission on one clock, each after its planned departure delay.

    The delay is where the trajectory's clock starts (stage 3 staggers departures for separation);
    returns UAV id -> None when started, or the reason it was not. ``navigation``: first set on every
    vehicle (in parallel, before the common clock starts) the waypoint-navigation parameters the
    mission's speeds were chosen for (``set_navigation``; a vehicle that refuses one is not started);
    what was set goes to ``notes[uav]``.
    """
    delays = {u.uav: (u.trajectory.t[0] if u.trajectory is not None else u.departure_delay) for u in plan.uavs}
    out: dict[str, str | None] = {}
    clients = _prepare_fleet(mission, vehicles, timeout, navigation, notes, out)
    t0 = time.monotonic() + 0.2

    def go(uav: str) -> None:
        client = clients[uav]
        link = vehicles[uav]
        try:
            time.sleep(max(0.0, t0 + delays.get(uav, 0.0) / time_scale - time.monotonic()))
            start_mission(client, autopilot_of(uav, link, mission))
            out[uav] = None
        except MissionProtocolError as exc:
            out[uav] = str(exc)
        finally:
            client.transport.close()

    in_threads(go, list(clients))
    return out


def _prepare_fleet(mission: Mission, vehicles: Mapping[str, VehicleLink], timeout: float, navigation: bool,
                   notes: dict[str, list[str]] | None, out: dict[str, str | None]) -> dict[str, MissionClient]:
    """Connect to every vehicle in parallel and (``navigation``) set its waypoint-navigation parameters;
    the clients of those ready to start, the reason of each that is not into ``out``."""
    clients: dict[str, MissionClient] = {}
    lock = threading.Lock()

    def prepare(uav: str) -> None:
        link = vehicles[uav]
        try:
            client = connect(link, timeout)
        except (MissionProtocolError, OSError) as exc:
            out[uav] = str(exc)
            return
        try:
            done = set_navigation(client, mission, uav, autopilot_of(uav, link, mission)) if navigation else []
        except MissionProtocolError as exc:
            out[uav] = f"navigation parameters: {exc}"
            client.transport.close()
            return
        with lock:
            clients[uav] = client
            if notes is not None:
                notes.setdefault(uav, []).extend(done)

    in_threads(prepare, list(vehicles))
    return clients


def in_threads(fn: Callable[[str], None], uavs: list[str]) -> None:
    """``fn(uav)`` for every UAV at once, one thread each; returns when all are done."""
    threads = [threading.Thread(target=fn, args=(uav,), daemon=True) for uav in uavs]
    for th in threads:
        th.start()
    for th in threads:
        th.join()


def autopilot_of(uav: str, link: VehicleLink, mission: Mission) -> Autopilot:
    """The link's autopilot, else the UAV's own in the mission, else PX4."""
    if link.autopilot is not None:
        return link.autopilot
    own = next((u.autopilot for u in mission.fleet if u.id == uav), None)
    return own or "px4"


def connect(link: VehicleLink, timeout: float = 15.0, transport: Transport | None = None) -> MissionClient:
    tr = transport or open_transport(link.url, signing_key=link.signing_key)
    client = MissionClient(tr, link.system_id, link.component_id, link.timing)
    client.wait_heartbeat(timeout)
    # ArduCopter streams GLOBAL_POSITION_INT / MISSION_CURRENT only when asked (../shared/sitl/README.md)
    for msg_id, interval_us in ((33, 100_000), (42, 1_000_000)):
        with contextlib.suppress(MissionProtocolError):
            client.command(511, float(msg_id), float(interval_us), timeout=1.0, retries=2)
    return client


@dataclass(frozen=True)
class TrajectoryOptions:
    rate_hz: float = 20.0  # setpoints per second of trajectory time (>= 10)
    time_scale: float = 1.0  # trajectory seconds per wall second (a sped-up simulator's factor)
    lead_in: float = 1.5  # trajectory seconds of the start setpoint streamed before the mode switch
    link_timeout: float = 3.0  # trajectory seconds without a heartbeat before the watchdog acts
    stream_timeout: float = 1.0  # trajectory seconds without a sent setpoint before the watchdog acts
    failsafe: Literal["hold", "rtl"] = "hold"
    start_timeout: float = 20.0  # wall seconds to connect, arm and switch mode
    # trajectory seconds to wait for touchdown, counted from when the vehicle is within land_radius (horizontally)
    # of its last setpoint past the end (a vehicle that trails the plan gets there late); approach_timeout:
    # trajectory seconds past the end a vehicle not yet there is waited for
    land_timeout: float = 10.0
    land_radius: float = 2.0
    approach_timeout: float = 30.0
    touchdown_height: float = 0.05  # metres above home (and < 0.3 m/s) that count as landed (no land detector)
    clock: Literal["vehicle", "wall"] = "vehicle"  # what trajectory time runs on (see VehicleClock)
    takeoff_altitude: float = 1.0  # m: both stacks climb here (ArduPilot by NAV_TAKEOFF) before the clock runs
    navigation: bool = True  # set the navigation parameters (limits of GUIDED / OFFBOARD shaping) first
    telemetry_hz: float = 20.0  # GLOBAL_POSITION_INT asked for on the GCS's link (vehicle clock, touchdown)
    headroom: float = 1.3  # the vehicle's speed / acceleration limits set this far above the UAV's (see
    # builder.navigation_parameters): room for the position controller to correct its errors
    arm_lead: float = 2.0  # trajectory seconds before a later departure that its vehicle arms (and takes off)
    splice_tolerance: float = 1.0  # metres the new trajectory of a splice may start from the old one at `at`
    # wall seconds the setpoints lead the vehicle's clock: the newest position's way to the GCS plus the
    # setpoint's way back (x time_scale in trajectory time); None: the autopilot's own (LATENCY). Without it
    # the stacks trailed the plan by a steady 0.15 (ArduCopter) / 0.3 s (PX4) at 5x: the clock is the newest
    # message's boot time, already old on arrival
    latency: float | None = None
    # 1/s: the airframe's linear air drag per unit of mass, fed forward as the acceleration that holds the planned
    # velocity against it (drag x velocity). PX4's position controller otherwise carries the drag in its velocity
    # integrator, which lags every change of speed: PX4 v1.16.0's SIH quadcopter (SIH_KDV 1 N s/m, SIH_MASS 1 kg)
    # overshot each stop by 4-5 m and fell 8-12 m behind after it (docs/mavlink.md, session 6). 0: none
    drag: float = 0.0

    def __post_init__(self) -> None:
        if self.rate_hz < 10:
            raise ValueError("rate_hz must be >= 10 setpoints per second")
        if not 0.0 <= self.drag <= 10.0:
            raise ValueError("drag must be within 0-10 per second")
        if self.time_scale <= 0:
            raise ValueError("time_scale must be > 0")


# the median lag of each stack behind the plan at 5x (docs/mavlink.md, session 4), in wall seconds
LATENCY: dict[str, float] = {"px4": 0.01, "ardupilot": 0.02}

OFFBOARD_LOSS = "COM_OF_LOSS_T"  # PX4's offboard-loss timeout parameter (s; COM_OBL_RC_ACT says what it does)
OFFBOARD_GRACE = 1.0  # wall s the vehicle's own offboard-loss failsafe waits past the GCS's stream watchdog
COM_OF_LOSS_T_MAX = 60.0  # s, the parameter's range in PX4 v1.16.0


def offboard_loss_time(options: TrajectoryOptions) -> float:
    """PX4's offboard-loss timeout (COM_OF_LOSS_T, the vehicle's seconds) for a flight with ``options``.

    The vehicle's failsafe is the second line behind the GCS's watchdog (``stream_timeout``, trajectory seconds
    = the vehicle's), so it waits that long plus ``OFFBOARD_GRACE`` wall seconds at ``time_scale`` for the
    watchdog's own switch to hold: a wall-clock stall of the GCS costs ``time_scale`` times as much vehicle
    time (PX4's SITL start script scales its 1 s default by the speed factor for the same reason).
    """
    return min(options.stream_timeout + OFFBOARD_GRACE * options.time_scale, COM_OF_LOSS_T_MAX)


class Phase(Enum):
    """Where one vehicle's trajectory flight is (``VehicleResult.phase``, reported through ``on_phase``)."""

    PENDING = "pending"  # not started yet
    CONNECTING = "connecting"  # link, telemetry, navigation parameters
    WAITING = "waiting"  # on the ground, disarmed, until arm_lead before its later departure
    ARMING = "arming"
    TAKING_OFF = "taking_off"  # climbing to takeoff_altitude (before the fleet's clock reaches its departure)
    TRACKING = "tracking"  # following the trajectory's setpoints
    LANDING = "landing"  # past the end: the last (ground) setpoint held until touchdown
    LANDED = "landed"  # touched down and disarmed
    ABORTED = "aborted"  # stopped by abort() or the watchdog, switched to the abort / failsafe mode
    LOST = "lost"  # its link went quiet: the failsafe command may not have reached it (its own failsafe acts)
    FAILED = "failed"  # could not start (connect, parameters, arming refused)


TERMINAL_PHASES = frozenset({Phase.LANDED, Phase.ABORTED, Phase.LOST, Phase.FAILED})
AbortAction = Literal["rtl", "land", "hold"]


@dataclass
class VehicleResult:
    """One vehicle's trajectory flight."""

    uav: str
    phase: Phase = Phase.PENDING
    completed: bool = False  # flown to the end of its trajectory (and landed, or land_timeout passed)
    setpoints: int = 0
    error: str | None = None
    watchdog: list[str] = field(default_factory=list)
    landed: bool = False  # touchdown seen after the end (the last setpoint held until then), then disarmed
    start: float | None = None  # time.monotonic() at trajectory time 0 (the fleet's common start)
    vehicle_start: float | None = None  # the vehicle's own clock (time_boot_ms, s) at trajectory time 0
    notes: list[str] = field(default_factory=list)
    phases: list[tuple[Phase, float]] = field(default_factory=list)  # (phase entered, time.monotonic())


@dataclass
class TrajectoryResult:
    """The fleet's trajectory flight: one ``VehicleResult`` per UAV."""

    vehicles: dict[str, VehicleResult]
    start: float | None = None  # time.monotonic() at trajectory time 0

    def __getitem__(self, uav: str) -> VehicleResult:
        return self.vehicles[uav]

    @property
    def completed(self) -> bool:
        return all(r.completed for r in self.vehicles.values())

    @property
    def landed(self) -> bool:
        return all(r.landed for r in self.vehicles.values())


@dataclass(frozen=True)
class FlightSample:
    """One GLOBAL_POSITION_INT of a vehicle in trajectory mode, next to where its trajectory is then."""

    uav: str
    tau: float  # trajectory time on the vehicle's own clock
    position: tuple[float, float, float]  # mission-local ENU, metres (height = depot + relative_alt)
    velocity: tuple[float, float, float]  # ENU, m/s
    planned: tuple[float, float, float]  # the trajectory's position at tau

    @property
    def error(self) -> float:
        return float(np.linalg.norm(np.subtract(self.position, self.planned)))


def sample(traj: Trajectory | tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]], tau: float
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity of a sampled trajectory at time ``tau`` (linear interpolation).

    Outside the trajectory's time span the vehicle is to stay at its first / last position: the
    position is clamped and the velocity is zero (a rate of change of a held point).
    """
    if isinstance(traj, Trajectory):
        t, p, v = np.asarray(traj.t), np.asarray(traj.position), np.asarray(traj.velocity)
    else:
        t, p, v = traj
    if tau <= t[0] or tau >= t[-1]:
        return (p[0] if tau <= t[0] else p[-1]).copy(), np.zeros_like(p[0])
    k = int(np.clip(np.searchsorted(t, tau) - 1, 0, len(t) - 2))
    w = (tau - t[k]) / max(t[k + 1] - t[k], 1e-9)
    return p[k] + w * (p[k + 1] - p[k]), v[k] + w * (v[k + 1] - v[k])


class VehicleClock:
    """A transport wrapper that reads the vehicle's own clock off its messages (``time_boot_ms``).

    A SITL runs in lockstep at its speed-up, slower when the machine is loaded; the GCS's wall clock
    times ``time_scale`` does not follow it, so on a loaded machine wall-clock setpoints run ahead of
    the vehicle. A reader thread of its own takes every message off the link as it arrives (a consumer
    that reads late would otherwise date a backlog by when it read it) and queues it for ``recv``.
    ``now()`` is the newest ``time_boot_ms`` plus the wall time since it arrived times ``time_scale``
    (at most ``max_extrapolation`` vehicle seconds): the vehicle's present to within a message interval.
    None until a message with a boot time arrived.
    """

    def __init__(self, transport: Transport, system_id: int, time_scale: float, max_extrapolation: float = 2.0
                 ) -> None:
        self.transport, self.system_id, self.time_scale = transport, system_id, time_scale
        self.max_extrapolation = max_extrapolation
        self.lateness: list[float] = []  # s each message came later than the least delayed of the last 1 s
        self._boot: float | None = None
        self._at = 0.0
        self.rate = time_scale  # the vehicle's seconds per wall second, measured (a loaded SITL runs slower)
        self._rate_at = 0.0
        self._points: collections.deque[tuple[float, float]] = collections.deque()  # (arrival, boot), last 5 s
        self._best: collections.deque[tuple[float, float]] = collections.deque()  # (arrival, boot - rate x arrival)
        self._lock = threading.Lock()
        self._inbox: queue.Queue[Message] = queue.Queue(maxsize=1000)
        self.last_heartbeat: Message | None = None  # the newest HEARTBEAT of the autopilot (component 1)
        self.last_heartbeat_at = time.monotonic()  # when it arrived
        self.last_position: Message | None = None  # the newest GLOBAL_POSITION_INT
        self.landed_state: int | None = None  # the newest EXTENDED_SYS_STATE.landed_state (None: none, or 0)
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True, name=f"vehicle-clock-{system_id}")
        self._reader.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.transport.recv(0.05)
            except Exception:  # a closed link ends the reader; recv() then times out
                return
            if msg is None:
                continue
            if msg.get_srcSystem() == self.system_id:
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.last_heartbeat, self.last_heartbeat_at = msg, time.monotonic()
                elif kind == "GLOBAL_POSITION_INT":
                    self.last_position = msg
                elif kind == "EXTENDED_SYS_STATE":
                    self.landed_state = int(msg.landed_state) or None  # 0: MAV_LANDED_STATE_UNDEFINED
                boot = getattr(msg, "time_boot_ms", None)
                if boot is not None:
                    now, t = time.monotonic(), boot / 1000.0
                    with self._lock:
                        if self._boot is not None and t < self._boot - 10.0:  # a reboot: start over
                            self._boot = None
                            self._points.clear()
                            self._best.clear()
                        if self._boot is None or t > self._boot:
                            self._boot, self._at = t, now
                            self._note_boot(t, now)
            while True:  # a consumer that does not keep up loses the oldest messages, as a socket buffer would
                try:
                    self._inbox.put_nowait(msg)
                    break
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        self._inbox.get_nowait()

    def _note_boot(self, t: float, now: float) -> None:
        """Keep the least delayed message of the last second (the one whose boot time, run on at the measured
        rate, says the latest present) and the rate itself, from the least delayed messages 4 s apart."""
        pts = self._points
        pts.append((now, t))
        while pts[0][0] < now - 5.0:
            pts.popleft()
        if now - self._rate_at > 1.0 and now - pts[0][0] > 3.0:
            self._rate_at = now

            def least_delayed(a: float, b: float) -> tuple[float, float]:
                return max((p for p in pts if a <= p[0] <= b), key=lambda p: p[1] - self.time_scale * p[0])

            e, late = least_delayed(pts[0][0], pts[0][0] + 1.0), least_delayed(now - 1.0, now)
            if late[0] - e[0] > 2.0:
                self.rate = min(max((late[1] - e[1]) / (late[0] - e[0]), 0.2 * self.time_scale),
                                1.2 * self.time_scale)
                self._best.clear()
                for a, b in pts:
                    if a >= now - 1.0:
                        self._push(a, b)
        self._push(now, t)
        if len(self.lateness) < 100_000:
            self.lateness.append(self._best[0][1] - (t - self.rate * now))

    def _push(self, arrival: float, boot: float) -> None:
        key = boot - self.rate * arrival
        best = self._best
        while best and best[-1][1] <= key:
            best.pop()
        best.append((arrival, key))
        while best[0][0] < arrival - 1.0:
            best.popleft()

    def summary(self) -> str:
        """How late the vehicle's messages reached the GCS's reader (one that falls behind shows here), and the
        vehicle's measured rate (a loaded SITL runs slower than its speed-up)."""
        if not self.lateness:
            return "vehicle clock: no time_boot_ms seen"
        p50, p99 = np.percentile(self.lateness, [50, 99])
        return (f"vehicle clock: messages {p50:.2f} / {p99:.2f} / {max(self.lateness):.2f} s (median / 99th "
                f"percentile / max) later than the least delayed of the second before; last measured rate "
                f"{self.rate:.2f} vehicle s per wall s")

    def send(self, msg: Message) -> None:
        self.transport.send(msg)

    def recv(self, timeout: float) -> Message | None:
        try:
            return self._inbox.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def drain(self) -> None:
        """Drop every queued message (their news is in last_heartbeat / last_position / now())."""
        with contextlib.suppress(queue.Empty):
            while True:
                self._inbox.get_nowait()

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=1.0)
        self.transport.close()

    def now(self) -> float | None:
        """The newest boot time plus the wall time since it arrived times ``time_scale`` (at most
        ``max_extrapolation``): the vehicle's present to within a message interval when the reader keeps up.
        (Anchoring on the least delayed message of the last second at the measured rate was tried: the loaded
        SITLs' rate swung between 2x and 5x within seconds, and PX4 ended 100 m behind its plan.)"""
        with self._lock:
            if self._boot is None:
                return None
            ahead = (time.monotonic() - self._at) * self.time_scale
            return self._boot + min(ahead, self.max_extrapolation)



Arrays4 = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


class _Track:
    """The trajectory one vehicle flies (time, position, velocity, acceleration), swapped whole by a splice."""

    def __init__(self, traj: Trajectory) -> None:
        self.arrays = self._arrays(traj)

    @staticmethod
    def _arrays(traj: Trajectory) -> Arrays4:
        t, p, v = (np.asarray(x, dtype=np.float64) for x in (traj.t, traj.position, traj.velocity))
        acc = (np.asarray(traj.acceleration, dtype=np.float64) if traj.acceleration is not None
               else np.gradient(v, t, axis=0) if len(t) > 1 else np.zeros((len(t), 3)))
        return t, p, v, acc

    @property
    def end(self) -> float:
        return float(self.arrays[0][-1])

    def at(self, tau: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Position, velocity and acceleration at ``tau`` (held still, no feed-forward, outside the span)."""
        t, p, v, a = self.arrays  # one read: a splice swaps the tuple whole
        pos, vel = sample((t, p, v), tau)
        acc = sample((t, a, a), tau)[0] if t[0] < tau < t[-1] else np.zeros(3)
        return pos, vel, acc

    def splice(self, traj: Trajectory, at: float, tolerance: float) -> None:
        """From trajectory time ``at`` on, fly ``traj`` (on the same clock); before it, the old one."""
        new = self._arrays(traj)
        if not new[0][0] <= at <= new[0][-1]:
            raise ValueError(f"at: {at:g} s is outside the new trajectory's span {new[0][0]:g}-{new[0][-1]:g} s")
        jump = float(np.linalg.norm(self.at(at)[0] - sample((new[0], new[1], new[2]), at)[0]))
        if jump > tolerance:
            raise ValueError(f"trajectory: starts {jump:.2f} m from the flown one at {at:g} s "
                             f"(splice_tolerance {tolerance:g} m)")
        old = self.arrays
        keep = old[0] < at
        head = [x[keep] for x in old]
        pos, vel, acc = self.at(at)
        mid = [np.array([at]), pos[None], vel[None], acc[None]]
        later = new[0] > at
        tail = [x[later] for x in new]
        t, p, v, a = (np.concatenate([h, m, s]) for h, m, s in zip(head, mid, tail, strict=True))
        self.arrays = (t, p, v, a)


class _Stream:
    """The setpoint sender of one vehicle (its own thread, so commands can block meanwhile)."""

    def __init__(self, transport: Transport, link: VehicleLink, autopilot: Autopilot, track: _Track,
                 frame: LocalFrame, home: NDArray[np.float64], options: TrajectoryOptions,
                 clock: Callable[[], float]) -> None:
        self.transport, self.link, self.autopilot, self.track = transport, link, autopilot, track
        self.frame, self.home, self.options, self.clock = frame, home, options, clock
        self.floor: tuple[float, float] | None = None  # (height above home, until trajectory time)
        self.descent = 0.0  # m/s: past the end, the last position sinks at this rate (see message)
        self.home_local = np.zeros(3)  # PX4: ENU of its home in its local (EKF origin) frame, HOME_POSITION x, y, z
        self.stop = threading.Event()
        self.sent = 0
        self.last_sent = time.monotonic()
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"setpoints-{link.system_id}")

    def hold_floor(self, h: float) -> None:
        """Hold ``h`` metres above home in the setpoints until the trajectory climbs through it."""
        t, p = self.track.arrays[0], self.track.arrays[1]
        above = np.flatnonzero(p[:, 2] - self.home[2] >= h)
        self.floor = (h, float(t[above[0]]) if len(above) else float(t[-1]))

    def message(self, tau: float) -> object:
        pos, vel, acc = self.track.at(tau)
        stamp = int(max(tau, 0.0) * 1000) & 0xFFFFFFFF
        rel = pos - self.home
        if self.floor is not None and tau < self.floor[1] and rel[2] < self.floor[0]:
            rel[2], vel[2], acc[2] = self.floor[0], 0.0, 0.0  # hold the take-off height until the
            pos = rel + self.home  # trajectory climbs through it
        if self.descent > 0.0 and tau > (end := self.track.end):
            # PX4's land detector sees ground contact only while its setpoint commands a descent
            # (MulticopterLandDetector: low thrust and trajectory_setpoint.vz above its threshold): a still
            # ground setpoint leaves a vehicle that reaches the pad after the plan's end never "landed"
            rel[2] -= self.descent * (tau - end)
            vel[2] = -self.descent
            pos = rel + self.home
        acc = acc + self.options.drag * vel  # the drag the vehicle must overcome to hold vel (see TrajectoryOptions)
        if self.autopilot == "px4":  # local NED: the EKF origin, home at home_local in it
            loc = rel + self.home_local
            return mavlink2.MAVLink_set_position_target_local_ned_message(
                stamp, self.link.system_id, self.link.component_id, mavlink2.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_POS_VEL_ACC, float(loc[1]), float(loc[0]), float(-loc[2]),
                float(vel[1]), float(vel[0]), float(-vel[2]), float(acc[1]), float(acc[0]), float(-acc[2]), 0, 0)
        g = self.frame.to_geodetic(pos)
        return mavlink2.MAVLink_set_position_target_global_int_message(
            stamp, self.link.system_id, self.link.component_id, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            TYPE_MASK_POS_VEL_ACC, to_e7(float(g[0])), to_e7(float(g[1])), float(rel[2]),
            float(vel[1]), float(vel[0]), float(-vel[2]), float(acc[1]), float(acc[0]), float(-acc[2]), 0, 0)

    def _run(self) -> None:
        period = 1.0 / (self.options.rate_hz * self.options.time_scale)
        next_at = beat_at = time.monotonic()
        latency = self.options.latency if self.options.latency is not None else LATENCY[self.autopilot]
        lead = latency * self.options.time_scale
        while not self.stop.is_set():
            tau = self.clock()
            tau = tau + lead if tau > 0.0 else tau  # the lead-in (and a start at 0) is not hurried
            if next_at >= beat_at:  # the GCS's HEARTBEAT, 1 Hz of vehicle time (PX4 v1.16.0 reports the
                beat_at = next_at + 1.0 / self.options.time_scale  # ground station lost without one)
                self.transport.send(mavlink2.MAVLink_heartbeat_message(
                    mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))
            self.transport.send(self.message(tau))
            self.sent += 1
            self.last_sent = time.monotonic()
            next_at += period
            delay = next_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_at = time.monotonic()


class _StartGate:
    """Where the fleet's vehicles meet before trajectory time runs: it starts once every vehicle arrived
    (or left it, aborted); a vehicle that fails to start fails the gate for all (they start together)."""

    def __init__(self, count: int) -> None:
        self.missing = count
        self.start: float | None = None
        self.broken = False
        self.cond = threading.Condition()

    def arrive(self, timeout: float, check: Callable[[], None]) -> float:
        """Wait for the others; returns the fleet's start (time.monotonic()). ``check`` may raise (an abort)."""
        deadline = time.monotonic() + timeout
        with self.cond:
            self._gone()
            while self.start is None and not self.broken:
                if time.monotonic() > deadline:
                    self.broken = True
                    self.cond.notify_all()
                    break
                self.cond.wait(0.1)
                check()
            if self.start is None:
                raise threading.BrokenBarrierError
            return self.start

    def leave(self) -> None:
        with self.cond:
            self._gone()

    def fail(self) -> None:
        with self.cond:
            self.broken = True
            self.cond.notify_all()

    def _gone(self) -> None:
        self.missing -= 1
        if self.missing <= 0 and self.start is None:
            self.start = time.monotonic()
        self.cond.notify_all()


class _Abort(Exception):
    """The watchdog's (or the operator's) reason to stop streaming, and what to switch the vehicle to."""

    def __init__(self, reason: str, action: AbortAction, phase: Phase = Phase.ABORTED) -> None:
        super().__init__(reason)
        self.action, self.phase = action, phase


class TrajectoryFlight:
    """Fly every listed UAV's trajectory by streamed setpoints, all on one clock (trajectory mode).

    ``run()`` blocks until every vehicle is down, aborted, lost or failed. From other threads:
    ``abort()`` stops vehicles (RTL, LAND or hold), ``splice()`` switches one onto a new trajectory from a
    moment of the shared clock on (re-planning). ``on_phase(uav, phase)`` and ``on_sample(sample)`` are called
    from the vehicles' threads (keep them short); ``transport(link)`` opens a link (default: its URL).
    """

    def __init__(self, plan: Plan, mission: Mission, links: Mapping[str, VehicleLink],
                 options: TrajectoryOptions | None = None,
                 transport: Callable[[VehicleLink], Transport] | None = None,
                 on_sample: Callable[[FlightSample], None] | None = None,
                 on_phase: Callable[[str, Phase], None] | None = None) -> None:
        self.plan, self.mission, self.options = plan, mission, options or TrajectoryOptions()
        self.links = dict(links)
        self.open = transport or (lambda link: open_transport(link.url, signing_key=link.signing_key))
        self.on_sample, self.on_phase = on_sample, on_phase
        self.frame = LocalFrame.of(mission.origin)
        self.home = np.asarray(mission.depot.position, dtype=np.float64)
        self.result = TrajectoryResult({uav: VehicleResult(uav) for uav in self.links})
        self.gate = _StartGate(len(self.links))
        plans = {u.uav: u for u in plan.uavs}
        self._vehicles = {uav: _Vehicle(self, uav, link, plans.get(uav)) for uav, link in self.links.items()}
        self._ran = False
        self._lock = threading.Lock()

    def run(self) -> TrajectoryResult:
        """Fly; blocks until every vehicle ended its flight (once per TrajectoryFlight)."""
        with self._lock:
            if self._ran:
                raise RuntimeError("a TrajectoryFlight runs once")
            self._ran = True
        with ThreadPoolExecutor(max_workers=max(1, len(self._vehicles)), thread_name_prefix="trajectory") as pool:
            for f in [pool.submit(v.run) for v in self._vehicles.values()]:
                f.result()
        self.result.start = self.gate.start
        return self.result

    def abort(self, uavs: set[str] | None = None, action: AbortAction = "rtl") -> None:
        """Stop ``uavs`` (default: all) now: in the air switched to ``action``, on the ground not started."""
        unknown = set(uavs or ()) - set(self._vehicles)
        if unknown:
            raise ValueError(f"uavs: not in this flight: {sorted(unknown)}")
        for uav in (uavs if uavs is not None else set(self._vehicles)):
            self._vehicles[uav].abort_with(action)

    def splice(self, uav: str, trajectory: Trajectory, at: float) -> None:
        """From trajectory time ``at`` (the fleet's clock, not yet passed) fly ``trajectory`` instead.

        ``trajectory`` is on the same clock; its position at ``at`` must be within ``splice_tolerance`` of
        the old one's. Raises ValueError (naming the field) otherwise, or when the vehicle's flight ended.
        """
        vehicle = self._vehicles.get(uav)
        if vehicle is None:
            raise ValueError(f"uav: {uav!r} is not in this flight")
        vehicle.splice(trajectory, at)

    def clock(self) -> float:
        """Trajectory time on the GCS's wall clock: negative during the lead-in, shared by every vehicle."""
        start = self.gate.start
        if start is None:
            return -self.options.lead_in
        return (time.monotonic() - start) * self.options.time_scale


class _Vehicle:
    """One vehicle's flight through its phases (its own thread; ``TrajectoryFlight`` runs one per UAV)."""

    def __init__(self, flight: TrajectoryFlight, uav: str, link: VehicleLink, up: UavPlan | None) -> None:
        self.flight, self.uav, self.link, self.options = flight, uav, link, flight.options
        self.res = flight.result.vehicles[uav]
        self.autopilot = autopilot_of(uav, link, flight.mission)
        self.track = _Track(up.trajectory) if up is not None and up.trajectory is not None else None
        self.client: MissionClient | None = None
        self.vclock: VehicleClock | None = None
        self.stream: _Stream | None = None
        self.own_start: float | None = None  # the vehicle's clock at the fleet's trajectory time 0
        self.offboard_loss_was: float | None = None  # PX4's COM_OF_LOSS_T before the flight set it
        self.armed = self.arrived = False
        self._abort: AbortAction | None = None
        self._lock = threading.Lock()

    # --- requests from other threads

    def abort_with(self, action: AbortAction) -> None:
        with self._lock:
            self._abort = self._abort or action

    def splice(self, trajectory: Trajectory, at: float) -> None:
        with self._lock:
            if self.track is None:
                raise ValueError(f"uav: {self.uav} has no trajectory to splice into")
            if self.res.phase in TERMINAL_PHASES:
                raise ValueError(f"uav: {self.uav}'s flight has ended ({self.res.phase.value})")
            if self.flight.gate.start is not None and at < (now := self.tau()):
                raise ValueError(f"at: {at:g} s has passed ({self.uav} is at {now:.2f} s)")
            self.track.splice(trajectory, at, self.options.splice_tolerance)

    # --- the flight

    def run(self) -> None:
        try:
            if self.track is None:
                raise MissionProtocolError(FailureKind.REFUSED, f"{self.uav}: no trajectory in the plan")
            self._connect()
            departure = float(self.track.arrays[0][0])
            deferred = departure > self.options.arm_lead
            if not deferred:
                self._arm_and_take_off()
            self._start_with_the_fleet()
            if deferred:
                self._enter(Phase.WAITING)
                while self.tau() < departure - self.options.arm_lead:
                    self._check()
                    assert self.client is not None
                    self.client.next_message(frozenset({"HEARTBEAT"}), 0.05)
                self._arm_and_take_off()
            self._track()
            self._land()
        except _Abort as exc:
            self._stop(exc)
        except (MissionProtocolError, threading.BrokenBarrierError, OSError) as exc:
            self.res.error = str(exc) or type(exc).__name__
            self._enter(Phase.FAILED)
            if not self.arrived:
                self.flight.gate.fail()
        finally:
            if self.stream is not None:
                self.stream.stop.set()
                if self.stream.thread.ident is not None:  # started (ArduPilot: only after its take-off)
                    self.stream.thread.join(timeout=2.0)
                self.res.setpoints = self.stream.sent
            if self.client is not None:
                if self.autopilot == "px4":
                    with contextlib.suppress(OSError):
                        _streams(self.client, PX4_QUIET, 0)
                    self._restore_offboard_loss()
                self.res.notes.append(self.vclock.summary() if self.vclock is not None else "")
                self.client.transport.close()

    def _enter(self, phase: Phase) -> None:
        self.res.phase = phase
        self.res.phases.append((phase, time.monotonic()))
        if self.flight.on_phase is not None:
            try:
                self.flight.on_phase(self.uav, phase)
            except Exception:  # an observer's bug must not drop a vehicle mid-air
                log.exception("on_phase callback failed")

    def _check(self) -> None:
        """Raise the operator's abort, if one was asked for."""
        with self._lock:
            action = self._abort
        if action is not None:
            raise _Abort("aborted by the operator", action)

    def tau(self) -> float:
        """This vehicle's trajectory time: its own clock since the fleet's start (or the wall clock)."""
        if self.flight.gate.start is None:
            return -self.options.lead_in
        if self.own_start is not None and self.vclock is not None and (now := self.vclock.now()) is not None:
            return now - self.own_start
        return self.flight.clock()

    def _connect(self) -> None:
        """Link, telemetry, navigation parameters; the setpoint stream set up (PX4: started, before OFFBOARD)."""
        self._enter(Phase.CONNECTING)
        assert self.track is not None
        self.vclock = VehicleClock(self.flight.open(self.link), self.link.system_id, self.options.time_scale)
        self.client = client = connect(self.link, self.options.start_timeout, transport=self.vclock)
        if self.autopilot == "px4":
            _streams(client, PX4_QUIET, -1)
            _streams(client, ("EXTENDED_SYS_STATE",), 1e6 / 2)  # its land detector: the touchdown (_Touchdown)
        _ask_position(client, self.options.telemetry_hz)
        if self.options.navigation:
            self.res.notes += set_navigation(client, self.flight.mission, self.uav, self.autopilot,
                                             self.options.headroom, self.options.drag)
        self._check()
        if self.autopilot == "px4":
            self._set_offboard_loss()
        self.stream = _Stream(client.transport, self.link, self.autopilot, self.track, self.flight.frame,
                              self.flight.home, self.options, self.tau)
        self.stream.hold_floor(self.options.takeoff_altitude)
        if self.autopilot == "px4":
            self.stream.descent = _land_speed(self.flight.mission, self.uav)
        if self.autopilot == "ardupilot":
            set_mode(client, self.autopilot, "guided")
        else:
            self.stream.thread.start()
            lead_end = time.monotonic() + self.options.lead_in / self.options.time_scale  # stream before the switch
            while time.monotonic() < lead_end:
                client.next_message(frozenset({"HEARTBEAT"}), max(0.0, lead_end - time.monotonic()))

    def _set_offboard_loss(self) -> None:
        """Set PX4's offboard-loss timeout to ``offboard_loss_time`` and confirm it by reading it back (PX4 may
        clamp a confirmed value a moment later), before any OFFBOARD: at PX4's default a GCS stall shorter than
        its own watchdog's would throw the vehicle out of offboard. The old value is noted and put back after
        the flight (``_restore_offboard_loss``); one the vehicle does not take fails the flight before arming."""
        assert self.client is not None
        want = float32(offboard_loss_time(self.options))
        try:
            old, _ = self.client.read_param(OFFBOARD_LOSS)
            if old != want:
                self.client.set_param(OFFBOARD_LOSS, want)
            got, _ = self.client.read_param(OFFBOARD_LOSS)
        except MissionProtocolError as exc:
            raise MissionProtocolError(exc.kind, f"{OFFBOARD_LOSS} (offboard-loss failsafe): {exc}", exc.code) from exc
        if got != want:
            raise MissionProtocolError(FailureKind.REFUSED, f"{OFFBOARD_LOSS} (offboard-loss failsafe): vehicle "
                                                            f"changed it to {got:g} after confirming {want:g}")
        self.offboard_loss_was = old
        self.res.notes.append(f"{OFFBOARD_LOSS} {old:g} -> {got:g} s (the {self.options.stream_timeout:g} s stream "
                              f"watchdog plus {OFFBOARD_GRACE:g} wall s at {self.options.time_scale:g}x)")

    def _restore_offboard_loss(self) -> None:
        """Put the vehicle's own offboard-loss timeout back as it was before the flight, and say so."""
        old = self.offboard_loss_was
        if old is None or self.client is None or old == float32(offboard_loss_time(self.options)):
            return
        try:
            self.client.set_param(OFFBOARD_LOSS, old)
            self.res.notes.append(f"{OFFBOARD_LOSS} restored to {old:g} s")
        except (MissionProtocolError, OSError) as exc:
            self.res.notes.append(f"{OFFBOARD_LOSS} left at {offboard_loss_time(self.options):g} s, not restored "
                                  f"to {old:g}: {exc}")

    def _start_with_the_fleet(self) -> None:
        """Meet the others at the gate; trajectory time 0 is when the last arrived (on each vehicle's clock)."""
        assert self.vclock is not None
        self.arrived = True  # counted at the gate from here on (an abort while waiting must not leave it again)
        start = self.flight.gate.arrive(self.options.start_timeout, self._check)
        if self.options.clock == "vehicle" and (now := self.vclock.now()) is not None:
            self.own_start = now - (time.monotonic() - start) * self.options.time_scale
        else:
            self.res.notes.append("trajectory time on the GCS's wall clock (no vehicle time seen)")
        self.res.start, self.res.vehicle_start = start, self.own_start

    def _arm_and_take_off(self) -> None:
        """ArduPilot (in GUIDED): arm, NAV_TAKEOFF, then stream. PX4 (already streaming): arm, then OFFBOARD."""
        assert self.client is not None and self.stream is not None
        self._check()
        self._enter(Phase.ARMING)
        arm(self.client)
        self.armed = True
        self._enter(Phase.TAKING_OFF)
        if self.autopilot == "ardupilot":
            self._take_off_ardupilot()
            self.stream.thread.start()
        else:
            self._home_in_local_frame()
            set_mode(self.client, self.autopilot, "offboard")
            self._climb_to(self.options.takeoff_altitude)  # PX4 ramps its take-off up (MPC_TKO_RAMP_T)

    def _home_in_local_frame(self, tries: int = 4) -> None:
        """PX4 sets its home at arming; its LOCAL_NED frame is the EKF origin, set when the estimator started.
        On v1.16.0 SIH the two were up to 1.2 m apart in height (it hovered at 1.1 m above home on a ground
        setpoint): the setpoints are placed at HOME_POSITION's x, y, z. A vehicle that sends none: at the origin."""
        assert self.client is not None and self.stream is not None and self.vclock is not None
        self.vclock.drain()  # a HOME_POSITION from before the arming is stale
        for _ in range(tries):
            self.client.transport.send(mavlink2.MAVLink_command_long_message(
                self.client.target_system, self.client.target_component, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                float(mavlink2.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0))
            msg = self.client.next_message(frozenset({"HOME_POSITION"}), 0.5)
            if msg is not None:
                self.stream.home_local = np.array([msg.y, msg.x, -msg.z], dtype=np.float64)
                self.res.notes.append(f"home in the vehicle's local frame: {msg.y:.2f} E, {msg.x:.2f} N, "
                                      f"{-msg.z:.2f} U m")
                return
        self.res.notes.append("no HOME_POSITION after arming: setpoints relative to the local origin")

    def _take_off_ardupilot(self) -> None:
        """ArduCopter in GUIDED stays on the ground on position targets alone (4.7.0-dev): MAV_CMD_NAV_TAKEOFF
        to ``takeoff_altitude`` first and wait until it is nearly there; the setpoints hold that height until the
        trajectory climbs through it. A vehicle without the command (the mock) is told so in a note."""
        assert self.client is not None
        h = self.options.takeoff_altitude
        result = self.client.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, h)
        if result == 3:  # MAV_RESULT_UNSUPPORTED
            self.res.notes.append("the vehicle does not take NAV_TAKEOFF: position targets from the ground")
            return
        if result != 0:
            raise _refused("take off", result)
        self._climb_to(h)

    def _climb_to(self, h: float, settle: float = 4.0) -> None:
        """Wait until the vehicle reports 80 % of ``h`` above home, or ``settle`` seconds of its own time passed
        (it takes off before its departure: both stacks spend seconds leaving the ground that the plan does not
        have). PX4 v1.16.0's altitude estimate near the ground is off by up to 0.6 m either way, so its climb is
        also taken as done after its 3 s take-off ramp (MPC_TKO_RAMP_T) and a second."""
        assert self.client is not None
        deadline = time.monotonic() + self.options.start_timeout
        first: float | None = None
        while time.monotonic() < deadline:
            self._check()
            msg = self.client.next_message(frozenset({"GLOBAL_POSITION_INT"}), 0.5)
            if msg is None:
                continue
            first = msg.time_boot_ms / 1000.0 if first is None else first
            if msg.relative_alt / 1000.0 >= 0.8 * h or msg.time_boot_ms / 1000.0 - first >= settle:
                return
        raise MissionProtocolError(FailureKind.TIMEOUT, f"did not reach the take-off height {h:g} m")

    def _track(self) -> None:
        """Follow the trajectory to its end, then hold the last (ground) setpoint until touchdown: up to
        ``land_timeout`` from when the vehicle is within ``land_radius`` of it (``approach_timeout`` at most)."""
        assert self.vclock is not None and self.stream is not None and self.track is not None
        self._enter(Phase.TRACKING)
        o = self.options
        watch = _Watchdog(self.autopilot, o, self.vclock, self.stream)
        down = _Touchdown(o, detector=self.autopilot == "px4")
        seen: Message | None = None
        near: float | None = None  # trajectory time the vehicle was first within land_radius after the end
        while True:
            tau = self.tau()
            end = self.track.end
            if tau >= end and down.landed:
                break
            if tau >= (near + o.land_timeout if near is not None else end + max(o.approach_timeout, o.land_timeout)):
                break
            self._check()
            self.vclock.drain()  # judged on the newest of each, dated on arrival: a backlog must not lag it
            time.sleep(0.02)
            watch.check()
            tau = self.tau()
            if tau >= end and self.res.phase is Phase.TRACKING:
                self._enter(Phase.LANDING)
            pos_msg = self.vclock.last_position
            if pos_msg is not None and pos_msg is not seen:
                seen = pos_msg
                ended = tau >= end and self.vclock.now() is not None
                down.update(pos_msg, ended, self.vclock.landed_state)
                if ended and near is None and self._off_the_end(pos_msg) <= o.land_radius:
                    near = max(tau, end)
                self._report(pos_msg, tau)
        self.res.completed = True
        self.res.landed = down.landed

    def _off_the_end(self, pos_msg: Message) -> float:
        """Horizontal metres between the vehicle and its trajectory's last position."""
        assert self.track is not None
        here = self.flight.frame.to_local(np.array([pos_msg.lat * 1e-7, pos_msg.lon * 1e-7,
                                                    self.flight.mission.origin.alt]))
        return float(np.linalg.norm(here[:2] - self.track.arrays[1][-1][:2]))

    def _report(self, pos_msg: Message, tau: float) -> None:
        if self.flight.on_sample is None:
            return
        frame = self.flight.frame
        local = frame.to_local(np.array([pos_msg.lat * 1e-7, pos_msg.lon * 1e-7, self.flight.mission.origin.alt]))
        local[2] = self.flight.home[2] + pos_msg.relative_alt / 1000.0
        assert self.track is not None
        planned = self.track.at(tau)[0]
        s = FlightSample(self.uav, tau, (float(local[0]), float(local[1]), float(local[2])),
                         (pos_msg.vy / 100.0, pos_msg.vx / 100.0, -pos_msg.vz / 100.0),
                         (float(planned[0]), float(planned[1]), float(planned[2])))
        try:
            self.flight.on_sample(s)
        except Exception:  # an observer's bug must not drop a vehicle mid-air
            log.exception("on_sample callback failed")

    def _land(self) -> None:
        """Disarm after touchdown (LANDED), or report the vehicle left holding its last setpoint."""
        if not self.res.landed:
            self.res.notes.append(f"no touchdown {self.options.land_timeout:g} s after reaching the last setpoint "
                                  f"(or {self.options.approach_timeout:g} s after the end): left armed, holding")
            return
        self._disarm_when_landed()
        self._enter(Phase.LANDED)

    def _disarm_when_landed(self) -> None:
        """Disarm after touchdown; a stack whose land detector has not yet said landed refuses (PX4: "Disarming
        denied: not landed"), so retry for ``land_timeout``; a vehicle that disarmed itself is fine too."""
        assert self.client is not None and self.vclock is not None
        deadline = time.monotonic() + 2.0 * self.options.land_timeout / self.options.time_scale
        landing = False
        while True:
            beat = self.vclock.last_heartbeat
            if beat is not None and not beat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED:
                return
            try:
                arm(self.client, False)
                return
            except MissionProtocolError as exc:
                if time.monotonic() > deadline:
                    self.res.notes.append(f"landed, but could not disarm: {exc}")
                    return
                if self.autopilot == "ardupilot" and not landing:
                    # ArduCopter 4.7.0-dev in GUIDED on its ground target never declares itself landed (the
                    # position controller keeps working): LAND mode, on the ground already, disarms on its own
                    with contextlib.suppress(MissionProtocolError):
                        set_mode(self.client, self.autopilot, "land")
                        landing = True
            time.sleep(0.5)

    def _stop(self, exc: _Abort) -> None:
        """The watchdog's or the operator's stop: an armed vehicle switched to the action, the rest not started."""
        self.res.watchdog.append(str(exc))
        self.res.error = str(exc)
        if not self.arrived:
            self.flight.gate.leave()
        if self.armed and self.client is not None:
            try:
                set_mode(self.client, self.autopilot, exc.action, urgent=True)
                self.res.watchdog.append(f"switched to {exc.action}")
            except MissionProtocolError as exc2:
                self.res.watchdog.append(f"could not switch to {exc.action}: {exc2}")
        self._enter(exc.phase)


class _Watchdog:
    """A vehicle's link, setpoint stream and mode, checked on every pass of its flight loop."""

    def __init__(self, autopilot: Autopilot, options: TrajectoryOptions, vclock: VehicleClock, stream: _Stream
                 ) -> None:
        self.autopilot, self.options, self.vclock, self.stream = autopilot, options, vclock, stream
        self.awake_since = self.last_pass = self.switched = time.monotonic()

    def check(self) -> None:
        o = self.options
        now = time.monotonic()
        if now - self.last_pass > 0.2:  # this thread was stalled itself (a loaded machine): so may the
            self.awake_since = now  # others have been; judge them only on time it was awake to see them
        self.last_pass = now
        beat = self.vclock.last_heartbeat  # one sent after the switch (a stale one shows the mode before)
        if beat is not None and self.vclock.last_heartbeat_at > self.switched + 1.0 / o.time_scale and \
                not _in_offboard(self.autopilot, beat.custom_mode):
            raise _Abort("vehicle left offboard / guided mode (its own failsafe)", o.failsafe)
        if (now - max(self.vclock.last_heartbeat_at, self.awake_since)) * o.time_scale > o.link_timeout:
            raise _Abort(f"link stalled: no heartbeat for {o.link_timeout:g} s", o.failsafe, Phase.LOST)
        if (now - max(self.stream.last_sent, self.awake_since)) * o.time_scale > o.stream_timeout:
            raise _Abort(f"setpoint stream stalled for {o.stream_timeout:g} s", o.failsafe)


class _Touchdown:
    """Touchdown after the end: by the vehicle's own land detector where it reports one and the stack has one
    that can be trusted in this mode (PX4: EXTENDED_SYS_STATE.landed_state ON_GROUND), else from
    GLOBAL_POSITION_INT: at the touchdown height and slow, or at rest for 1.5 s of its own time (a vehicle whose
    height on the pad reads off)."""

    def __init__(self, options: TrajectoryOptions, detector: bool) -> None:
        self.options, self.detector = options, detector
        self.still_since: float | None = None
        self.landed = False

    def update(self, pos_msg: Message, ended: bool, landed_state: int | None) -> None:
        speed = float(np.linalg.norm([pos_msg.vx, pos_msg.vy, pos_msg.vz])) / 100.0
        boot = pos_msg.time_boot_ms / 1000.0
        if speed >= 0.2:
            self.still_since = None
        elif self.still_since is None:
            self.still_since = boot
        if self.detector and landed_state is not None:  # a hovering vehicle is at rest too: its detector decides
            self.landed = ended and landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
            return
        at_rest = ended and self.still_since is not None and boot - self.still_since >= 1.5
        low = pos_msg.relative_alt / 1000.0 <= self.options.touchdown_height and speed < 0.3
        self.landed = ended and (low or at_rest)


def fly_trajectories(
    plan: Plan,
    mission: Mission,
    vehicles: Mapping[str, VehicleLink],
    options: TrajectoryOptions | None = None,
    cancel: threading.Event | None = None,
) -> dict[str, VehicleResult]:
    """``TrajectoryFlight(...).run()`` per UAV; ``cancel`` set: every vehicle to the failsafe mode."""
    options = options or TrajectoryOptions()
    flight = TrajectoryFlight(plan, mission, vehicles, options)
    done = threading.Event()
    if cancel is not None:
        def watch() -> None:
            while not done.wait(0.05):
                if cancel.is_set():
                    flight.abort(action=options.failsafe)
                    return

        threading.Thread(target=watch, daemon=True, name="trajectory-cancel").start()
    try:
        return flight.run().vehicles
    finally:
        done.set()


# PX4 v1.16.0's API link (the offboard one, MAVLink mode "onboard") streams these at up to 100 Hz of its own
# time: at a 5x speed-up thousands of messages a wall second, that the GCS's reader must parse before it
# sees the next GLOBAL_POSITION_INT. Switched off for the flight, back to their defaults after it.
PX4_QUIET = ("ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU", "ODOMETRY", "TIMESYNC",
             "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT", "SERVO_OUTPUT_RAW",
             "VFR_HUD", "ALTITUDE", "DISTANCE_SENSOR", "SYS_STATUS", "ESTIMATOR_STATUS", "VIBRATION",
             "ACTUATOR_OUTPUT_STATUS", "SCALED_IMU", "SCALED_PRESSURE", "UTM_GLOBAL_POSITION", "BATTERY_STATUS",
             # what was left on v1.16.0 at 5x on the ground (203 a wall second: GLOBAL_POSITION_INT 97, GPS_RAW_INT
             # 39, EXTENDED_SYS_STATE 24, these 5 each): none read in flight
             "GPS_RAW_INT", "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM", "PING", "SYSTEM_TIME", "LINK_NODE_STATUS",
             "TIME_ESTIMATE_TO_TARGET")


def _streams(client: MissionClient, names: tuple[str, ...], interval_us: float) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL for each of ``names`` (-1: off, 0: the vehicle's default), not waited for."""
    for name in names:
        msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
        if msg_id is not None:
            client.transport.send(mavlink2.MAVLink_command_long_message(
                client.target_system, client.target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, interval_us, 0, 0, 0, 0, 0))


def _ask_position(client: MissionClient, rate_hz: float) -> None:
    """Ask for GLOBAL_POSITION_INT on this link (ArduCopter streams it only when asked). Not waited for:
    a vehicle that streams it anyway (or a mock) need not acknowledge."""
    client.transport.send(mavlink2.MAVLink_command_long_message(
        client.target_system, client.target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6 / rate_hz, 0, 0, 0, 0, 0))


def _land_speed(mission: Mission, uav: str) -> float:
    """PX4's landing speed for the UAV, as ``set_navigation`` sets it (MPC_LAND_SPEED; 0.7 m/s, PX4's default,
    for a UAV not in the mission)."""
    own = next((u for u in mission.fleet if u.id == uav), None)
    return navigation_parameters(own, "px4")["MPC_LAND_SPEED"][0] if own is not None else 0.7


def _in_offboard(autopilot: Autopilot, custom_mode: int) -> bool:
    if autopilot == "px4":
        return (custom_mode >> 16) & 0xFF == 6
    return custom_mode == 4
