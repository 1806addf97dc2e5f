"""Flying: start uploaded missions, or fly the time-scaled trajectories directly (trajectory mode).

Trajectory mode keeps the plan's timing exactly (the mission items leave it to the autopilot's speed
controller): the GCS streams position + velocity setpoints sampled from each UAV's trajectory at
``rate_hz`` -- PX4 OFFBOARD with SET_POSITION_TARGET_LOCAL_NED (the stream started before the mode
switch, as PX4 requires), ArduPilot GUIDED with SET_POSITION_TARGET_GLOBAL_INT -- all vehicles on
one shared clock. A watchdog per vehicle switches it to hold (or RTL) when its stream or its link
stalls; the autopilot's own offboard-loss failsafe is the second line.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.builder import navigation_parameters
from gcs.mavlink.geodesy import LocalFrame, to_e7
from gcs.mavlink.items import Autopilot
from gcs.mavlink.protocol import FailureKind, LinkTiming, MissionClient, MissionProtocolError, float32
from gcs.mavlink.transport import Message, Transport, mavlink2, open_transport
from gcs.mavlink.upload import VehicleLink
from planner.model import Mission, Plan, Trajectory

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
# (param2, param3) of MAV_CMD_DO_SET_MODE per autopilot and mode
MODES: dict[str, dict[str, tuple[float, float]]] = {
    "px4": {"mission": (4, 4), "hold": (4, 3), "rtl": (4, 5), "offboard": (6, 0), "land": (4, 6)},
    "ardupilot": {"mission": (3, 0), "hold": (5, 0), "rtl": (6, 0), "offboard": (4, 0), "land": (9, 0),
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
                   headroom: float = 1.0) -> list[str]:
    """Set (and confirm by PARAM_VALUE) the waypoint-navigation parameters the mission's timing was built
    for (``builder.navigation_parameters``); returns what was done, for the operator.

    A parameter the vehicle does not answer for within a second (a mock, another firmware) is left as it
    is and said so; one it answers for but keeps at another value raises (``FailureKind.REFUSED``): its
    flight would not keep the plan's clock.
    """
    own = next((u for u in mission.fleet if u.id == uav), None)
    if own is None:
        return []
    wanted = navigation_parameters(own, autopilot, headroom)
    probe = MissionClient(client.transport, client.target_system, client.target_component,
                          LinkTiming(timeout=0.5, retries=1), client.cancel)
    bytewise = autopilot == "px4"
    done: list[str] = []
    kept: dict[str, float] = {}
    silent = 0
    for name, (value, ptype) in wanted.items():
        if silent >= 2:  # two unanswered in a row: a vehicle without these parameters, not a lost message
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
    clients: dict[str, MissionClient] = {}
    out: dict[str, str | None] = {}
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

    _in_threads(prepare, list(vehicles))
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

    _in_threads(go, list(clients))
    return out


def _in_threads(fn: Callable[[str], None], uavs: list[str]) -> None:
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
    land_timeout: float = 10.0  # trajectory seconds after the end to wait for touchdown before disarming
    touchdown_height: float = 0.05  # metres above home (and < 0.3 m/s) that count as landed
    clock: Literal["vehicle", "wall"] = "vehicle"  # what trajectory time runs on (see VehicleClock)
    takeoff_altitude: float = 1.0  # m: both stacks climb here (ArduPilot by NAV_TAKEOFF) before the clock runs
    navigation: bool = True  # set the navigation parameters (limits of GUIDED / OFFBOARD shaping) first
    telemetry_hz: float = 20.0  # GLOBAL_POSITION_INT asked for on the GCS's link (vehicle clock, touchdown)
    headroom: float = 1.3  # the vehicle's speed / acceleration limits set this far above the UAV's (see
    # builder.navigation_parameters): room for the position controller to correct its errors
    arm_lead: float = 2.0  # trajectory seconds before a later departure that its vehicle arms (and takes off)

    def __post_init__(self) -> None:
        if self.rate_hz < 10:
            raise ValueError("rate_hz must be >= 10 setpoints per second")
        if self.time_scale <= 0:
            raise ValueError("time_scale must be > 0")


@dataclass
class TrajectoryResult:
    uav: str
    completed: bool = False
    setpoints: int = 0
    error: str | None = None
    watchdog: list[str] = field(default_factory=list)
    landed: bool = False  # touchdown seen after the end (the last setpoint held until then), then disarmed
    start: float | None = None  # time.monotonic() at trajectory time 0 (the fleet's common start)
    vehicle_start: float | None = None  # the vehicle's own clock (time_boot_ms, s) at trajectory time 0
    notes: list[str] = field(default_factory=list)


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
        self._boot: float | None = None
        self._at = 0.0
        self._lock = threading.Lock()
        self._inbox: queue.Queue[Message] = queue.Queue(maxsize=1000)
        self.last_heartbeat: Message | None = None  # the newest HEARTBEAT of the autopilot (component 1)
        self.last_heartbeat_at = time.monotonic()  # when it arrived
        self.last_position: Message | None = None  # the newest GLOBAL_POSITION_INT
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
                boot = getattr(msg, "time_boot_ms", None)
                if boot is not None:
                    now, t = time.monotonic(), boot / 1000.0
                    with self._lock:
                        if self._boot is None or t > self._boot or t < self._boot - 10.0:  # newer (or a reboot)
                            self._boot, self._at = t, now
            while True:  # a consumer that does not keep up loses the oldest messages, as a socket buffer would
                try:
                    self._inbox.put_nowait(msg)
                    break
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        self._inbox.get_nowait()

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
        with self._lock:
            if self._boot is None:
                return None
            ahead = (time.monotonic() - self._at) * self.time_scale
            return self._boot + min(ahead, self.max_extrapolation)


class _Stream:
    """The setpoint sender of one vehicle (its own thread, so commands can block meanwhile)."""

    def __init__(self, transport: Transport, link: VehicleLink, autopilot: Autopilot, traj: Trajectory,
                 frame: LocalFrame, home: NDArray[np.float64], options: TrajectoryOptions,
                 clock: Callable[[], float]) -> None:
        self.transport, self.link, self.autopilot, self.traj = transport, link, autopilot, traj
        self.frame, self.home, self.options, self.clock = frame, home, options, clock
        self.arrays = (np.asarray(traj.t), np.asarray(traj.position), np.asarray(traj.velocity))
        t = self.arrays[0]
        acc = (np.asarray(traj.acceleration) if traj.acceleration is not None
               else np.gradient(self.arrays[2], t, axis=0) if len(t) > 1 else np.zeros((len(t), 3)))
        self.accel = (t, acc, acc)
        self.floor: tuple[float, float] | None = None  # (height above home, until trajectory time)
        self.stop = threading.Event()
        self.sent = 0
        self.last_sent = time.monotonic()
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"setpoints-{link.system_id}")

    def message(self, tau: float) -> object:
        pos, vel = sample(self.arrays, tau)
        t = self.arrays[0]
        acc = sample(self.accel, tau)[0] if t[0] < tau < t[-1] else np.zeros(3)  # held: no feed-forward
        stamp = int(max(tau, 0.0) * 1000) & 0xFFFFFFFF
        rel = pos - self.home
        if self.floor is not None and tau < self.floor[1] and rel[2] < self.floor[0]:
            rel[2], vel[2], acc[2] = self.floor[0], 0.0, 0.0  # ArduPilot: hold the take-off height until
            pos = rel + self.home  # the trajectory climbs through it
        if self.autopilot == "px4":  # local NED at home (the EKF origin)
            return mavlink2.MAVLink_set_position_target_local_ned_message(
                stamp, self.link.system_id, self.link.component_id, mavlink2.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_POS_VEL_ACC, float(rel[1]), float(rel[0]), float(-rel[2]),
                float(vel[1]), float(vel[0]), float(-vel[2]), float(acc[1]), float(acc[0]), float(-acc[2]), 0, 0)
        g = self.frame.to_geodetic(pos)
        return mavlink2.MAVLink_set_position_target_global_int_message(
            stamp, self.link.system_id, self.link.component_id, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            TYPE_MASK_POS_VEL_ACC, to_e7(float(g[0])), to_e7(float(g[1])), float(rel[2]),
            float(vel[1]), float(vel[0]), float(-vel[2]), float(acc[1]), float(acc[0]), float(-acc[2]), 0, 0)

    def _run(self) -> None:
        period = 1.0 / (self.options.rate_hz * self.options.time_scale)
        next_at = beat_at = time.monotonic()
        while not self.stop.is_set():
            tau = self.clock()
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


def fly_trajectories(
    plan: Plan,
    mission: Mission,
    vehicles: Mapping[str, VehicleLink],
    options: TrajectoryOptions | None = None,
    cancel: threading.Event | None = None,
) -> dict[str, TrajectoryResult]:
    """Fly every listed UAV's trajectory by streamed setpoints, all on one clock; blocks until done."""
    options = options or TrajectoryOptions()
    cancel = cancel or threading.Event()
    frame = LocalFrame.of(mission.origin)
    home = np.asarray(mission.depot.position, dtype=np.float64)
    plans = {u.uav: u for u in plan.uavs}
    results = {uav: TrajectoryResult(uav) for uav in vehicles}
    ready = threading.Barrier(len(vehicles)) if vehicles else None
    start_wall: list[float] = []
    start_lock = threading.Lock()

    def wall_clock() -> float:
        """Trajectory time on the GCS's wall clock: negative during the lead-in, shared by every vehicle."""
        if not start_wall:
            return -options.lead_in
        return (time.monotonic() - start_wall[0]) * options.time_scale

    def one(uav: str, link: VehicleLink) -> None:
        res = results[uav]
        up = plans.get(uav)
        if up is None or up.trajectory is None:
            res.error = f"{uav}: no trajectory in the plan"
            if ready:
                ready.abort()
            return
        autopilot = autopilot_of(uav, link, mission)
        client: MissionClient | None = None
        stream: _Stream | None = None
        vclock: VehicleClock | None = None
        own_start: list[float] = []  # the vehicle's clock at the fleet's trajectory time 0

        def clock() -> float:
            """This vehicle's trajectory time: its own clock since the fleet's start (or the wall clock)."""
            if not start_wall:
                return -options.lead_in
            if own_start and vclock is not None and (now := vclock.now()) is not None:
                return now - own_start[0]
            return wall_clock()

        try:
            vclock = VehicleClock(open_transport(link.url, signing_key=link.signing_key), link.system_id,
                                  options.time_scale)
            client = connect(link, options.start_timeout, transport=vclock)
            _ask_position(client, options.telemetry_hz)
            if options.navigation:
                res.notes += set_navigation(client, mission, uav, autopilot, options.headroom)
            stream = _Stream(client.transport, link, autopilot, up.trajectory, frame, home, options, clock)
            take_off_floor(stream, home, options.takeoff_altitude)
            # a departure later than arm_lead arms only then: both stacks disarm a vehicle that idles on
            # the ground (ArduCopter after 10 s, PX4 after COM_DISARM_PRFLT = 10 s)
            departure = float(up.trajectory.t[0])
            deferred = departure > options.arm_lead
            if autopilot == "ardupilot":
                set_mode(client, autopilot, "guided")
            else:
                stream.thread.start()
                lead_end = time.monotonic() + options.lead_in / options.time_scale  # stream before the switch
                while time.monotonic() < lead_end:
                    client.next_message(frozenset({"HEARTBEAT"}), max(0.0, lead_end - time.monotonic()))
            if not deferred:
                _arm_and_go(client, autopilot, options, res, stream, home)
            if ready:
                ready.wait(timeout=options.start_timeout)
            with start_lock:
                if not start_wall:
                    start_wall.append(time.monotonic())
            if options.clock == "vehicle" and (now := vclock.now()) is not None:
                own_start.append(now - (time.monotonic() - start_wall[0]) * options.time_scale)
            else:
                res.notes.append("trajectory time on the GCS's wall clock (no vehicle time seen)")
            if deferred:
                while clock() < departure - options.arm_lead:
                    if cancel.is_set():
                        raise _Abort("cancelled by the operator")
                    client.next_message(frozenset({"HEARTBEAT"}), 0.05)
                _arm_and_go(client, autopilot, options, res, stream, home)
            res.start = start_wall[0]
            res.vehicle_start = own_start[0] if own_start else None
            end = float(up.trajectory.t[-1])
            awake_since = last_pass = switched = time.monotonic()
            touchdown = False
            seen_position: Message | None = None
            still_since: float | None = None
            # past the end the last (landing) setpoint is held until the vehicle reports touchdown
            while not (touchdown and clock() >= end) and clock() < end + options.land_timeout:
                if cancel.is_set():
                    raise _Abort("cancelled by the operator")
                vclock.drain()  # judged on the newest of each, dated on arrival: a backlog must not lag it
                time.sleep(0.02)
                now = time.monotonic()
                if now - last_pass > 0.2:  # this thread was stalled itself (a loaded machine): so may the
                    awake_since = now  # others have been; judge them only on time it was awake to see them
                last_pass = now
                pos_msg = vclock.last_position
                if pos_msg is not None and pos_msg is not seen_position:
                    seen_position = pos_msg
                    speed = float(np.linalg.norm([pos_msg.vx, pos_msg.vy, pos_msg.vz])) / 100.0
                    # down: at the touchdown height, or (PX4 v1.16.0, whose height on the pad reads up to
                    # +0.6 m) at rest for 1.5 s of its own time after the trajectory ended on the ground
                    still_since = still_since if speed < 0.2 else None
                    if speed < 0.2 and still_since is None:
                        still_since = pos_msg.time_boot_ms / 1000.0
                    at_rest = (clock() >= end and still_since is not None
                               and pos_msg.time_boot_ms / 1000.0 - still_since >= 1.5 and vclock.now() is not None)
                    touchdown = (pos_msg.relative_alt / 1000.0 <= options.touchdown_height and speed < 0.3) or at_rest
                beat = vclock.last_heartbeat  # one sent after the switch (a stale one shows the mode before)
                if beat is not None and vclock.last_heartbeat_at > switched + 1.0 / options.time_scale and \
                        not _in_offboard(autopilot, beat.custom_mode):
                    raise _Abort("vehicle left offboard / guided mode (its own failsafe)")
                if (now - max(vclock.last_heartbeat_at, awake_since)) * options.time_scale > options.link_timeout:
                    raise _Abort(f"link stalled: no heartbeat for {options.link_timeout:g} s")
                if (now - max(stream.last_sent, awake_since)) * options.time_scale > options.stream_timeout:
                    raise _Abort(f"setpoint stream stalled for {options.stream_timeout:g} s")
            res.completed = True
            res.landed = touchdown
            if touchdown:
                _disarm_when_landed(client, vclock, autopilot, options, res)
            else:
                res.notes.append(f"no touchdown {options.land_timeout:g} s after the end: left armed, holding")
        except _Abort as exc:
            res.watchdog.append(str(exc))
            res.error = str(exc)
            if client is not None:
                try:
                    set_mode(client, autopilot, options.failsafe, urgent=True)
                    res.watchdog.append(f"switched to {options.failsafe}")
                except MissionProtocolError as exc2:
                    res.watchdog.append(f"could not switch to {options.failsafe}: {exc2}")
        except (MissionProtocolError, threading.BrokenBarrierError, OSError) as exc:
            res.error = str(exc) or type(exc).__name__
            if ready:
                ready.abort()
        finally:
            if stream is not None:
                stream.stop.set()
                if stream.thread.ident is not None:  # started (ArduPilot: only after its take-off)
                    stream.thread.join(timeout=2.0)
                res.setpoints = stream.sent
            if client is not None:
                client.transport.close()

    with ThreadPoolExecutor(max_workers=max(1, len(vehicles)), thread_name_prefix="trajectory") as pool:
        for f in [pool.submit(one, uav, link) for uav, link in vehicles.items()]:
            f.result()
    return results


def _ask_position(client: MissionClient, rate_hz: float) -> None:
    """Ask for GLOBAL_POSITION_INT on this link (ArduCopter streams it only when asked). Not waited for:
    a vehicle that streams it anyway (or a mock) need not acknowledge."""
    client.transport.send(mavlink2.MAVLink_command_long_message(
        client.target_system, client.target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6 / rate_hz, 0, 0, 0, 0, 0))


def _arm_and_go(client: MissionClient, autopilot: Autopilot, options: TrajectoryOptions, res: TrajectoryResult,
               stream: _Stream, home: NDArray[np.float64]) -> None:
    """ArduPilot (in GUIDED): arm, take off, then stream. PX4 (already streaming): arm, then OFFBOARD."""
    arm(client)
    if autopilot == "ardupilot":
        _take_off(client, options, res, stream, home)
        stream.thread.start()
    else:
        set_mode(client, autopilot, "offboard")
        _climb_to(client, options, options.takeoff_altitude)  # PX4 ramps its take-off up (MPC_TKO_RAMP_T)


def _take_off(client: MissionClient, options: TrajectoryOptions, res: TrajectoryResult, stream: _Stream,
              home: NDArray[np.float64]) -> None:
    """ArduCopter in GUIDED stays on the ground on position targets alone (4.7.0-dev): MAV_CMD_NAV_TAKEOFF
    to ``takeoff_altitude`` first, wait until it is nearly there, and hold that height in the setpoints
    until the trajectory climbs through it. A vehicle without the command (the mock) is told so in a note."""
    h = options.takeoff_altitude
    result = client.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, h)
    if result == 3:  # MAV_RESULT_UNSUPPORTED
        res.notes.append("the vehicle does not take NAV_TAKEOFF: position targets from the ground")
        return
    if result != 0:
        raise _refused("take off", result)
    _climb_to(client, options, h)


def take_off_floor(stream: _Stream, home: NDArray[np.float64], h: float) -> None:
    """Hold ``h`` metres above home in the setpoints until the trajectory climbs through it."""
    t, p = stream.arrays[0], stream.arrays[1]
    above = np.flatnonzero(p[:, 2] - home[2] >= h)
    stream.floor = (h, float(t[above[0]]) if len(above) else float(t[-1]))


def _climb_to(client: MissionClient, options: TrajectoryOptions, h: float, settle: float = 4.0) -> None:
    """Wait until the vehicle reports 80 % of ``h`` above home, or ``settle`` seconds of its own time have
    passed (it takes off before the trajectory's clock runs: both stacks spend seconds leaving the ground
    that the plan does not have). PX4 v1.16.0's altitude estimate near the ground is off by up to 0.6 m
    either way, so its climb is also taken as done after its 3 s take-off ramp (MPC_TKO_RAMP_T) and a second."""
    deadline = time.monotonic() + options.start_timeout
    first: float | None = None
    while time.monotonic() < deadline:
        msg = client.next_message(frozenset({"GLOBAL_POSITION_INT"}), 0.5)
        if msg is None:
            continue
        first = msg.time_boot_ms / 1000.0 if first is None else first
        if msg.relative_alt / 1000.0 >= 0.8 * h or msg.time_boot_ms / 1000.0 - first >= settle:
            return
    raise MissionProtocolError(FailureKind.TIMEOUT, f"did not reach the take-off height {h:g} m")


def _disarm_when_landed(client: MissionClient, vclock: VehicleClock, autopilot: Autopilot,
                        options: TrajectoryOptions, res: TrajectoryResult) -> None:
    """Disarm after touchdown; a stack whose land detector has not yet said landed refuses (PX4: "Disarming
    denied: not landed"), so retry for ``land_timeout``; a vehicle that disarmed itself is fine too."""
    deadline = time.monotonic() + 2.0 * options.land_timeout / options.time_scale
    landing = False
    while True:
        beat = vclock.last_heartbeat
        if beat is not None and not beat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED:
            return
        try:
            arm(client, False)
            return
        except MissionProtocolError as exc:
            if time.monotonic() > deadline:
                res.notes.append(f"landed, but could not disarm: {exc}")
                return
            if autopilot == "ardupilot" and not landing:
                # ArduCopter 4.7.0-dev in GUIDED on its ground target never declares itself landed (the
                # position controller keeps working): LAND mode, on the ground already, disarms on its own
                with contextlib.suppress(MissionProtocolError):
                    set_mode(client, autopilot, "land")
                    landing = True
        time.sleep(0.5)


def _in_offboard(autopilot: Autopilot, custom_mode: int) -> bool:
    if autopilot == "px4":
        return (custom_mode >> 16) & 0xFF == 6
    return custom_mode == 4


class _Abort(Exception):
    """The watchdog's reason to stop streaming."""
