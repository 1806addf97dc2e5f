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
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.geodesy import LocalFrame, to_e7
from gcs.mavlink.items import Autopilot
from gcs.mavlink.protocol import FailureKind, MissionClient, MissionProtocolError
from gcs.mavlink.transport import Transport, mavlink2, open_transport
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

    ArduCopter (seen on a real one): arm in GUIDED, switch to AUTO, then MAV_CMD_MISSION_START
    (ArduCopter ignores a repeated MISSION_START while its mission runs, so a retry is safe).
    PX4: current item 0, arm, then AUTO.MISSION, which starts the mission. No MISSION_START: PX4 jumps
    to its param1 item on every one it receives, so a retry after a lost ACK would restart the
    mission from the first item in mid-air.
    """
    if autopilot == "ardupilot":
        set_mode(client, autopilot, "guided")
        arm(client)
        set_mode(client, autopilot, "mission")
        result = client.command(mavlink2.MAV_CMD_MISSION_START, 1, 0)
        if result != 0:
            raise _refused("start the mission", result)
    else:
        client.set_current(0)
        arm(client)
        set_mode(client, autopilot, "mission")


def start_fleet_missions(plan: Plan, mission: Mission, vehicles: Mapping[str, VehicleLink],
                         time_scale: float = 1.0, timeout: float = 15.0) -> dict[str, str | None]:
    """Start every vehicle's uploaded mission on one clock, each after its planned departure delay.

    The delay is where the trajectory's clock starts (stage 3 staggers departures for separation);
    returns UAV id -> None when started, or the reason it was not.
    """
    delays = {u.uav: (u.trajectory.t[0] if u.trajectory is not None else u.departure_delay) for u in plan.uavs}
    clients: dict[str, MissionClient] = {}
    out: dict[str, str | None] = {}
    for uav, link in vehicles.items():
        try:
            clients[uav] = connect(link, timeout)
        except (MissionProtocolError, OSError) as exc:
            out[uav] = str(exc)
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

    threads = [threading.Thread(target=go, args=(uav,), daemon=True) for uav in clients]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return out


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
        next_at = time.monotonic()
        while not self.stop.is_set():
            tau = self.clock()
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

    def clock() -> float:
        """Trajectory time: negative during the lead-in, shared by every vehicle."""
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
        try:
            client = connect(link, options.start_timeout)
            stream = _Stream(client.transport, link, autopilot, up.trajectory, frame, home, options, clock)
            stream.thread.start()
            lead_end = time.monotonic() + options.lead_in / options.time_scale  # stream before the switch
            while time.monotonic() < lead_end:
                client.next_message(frozenset({"HEARTBEAT"}), max(0.0, lead_end - time.monotonic()))
            if autopilot == "ardupilot":
                set_mode(client, autopilot, "guided")
                arm(client)
            else:
                arm(client)
                set_mode(client, autopilot, "offboard")
            if ready:
                ready.wait(timeout=options.start_timeout)
            with start_lock:
                if not start_wall:
                    start_wall.append(time.monotonic())
            res.start = start_wall[0]
            end = float(up.trajectory.t[-1])
            last_beat = awake_since = last_pass = time.monotonic()
            touchdown = False
            # past the end the last (landing) setpoint is held until the vehicle reports touchdown
            while not (touchdown and clock() >= end) and clock() < end + options.land_timeout:
                if cancel.is_set():
                    raise _Abort("cancelled by the operator")
                msg = client.next_message(frozenset({"HEARTBEAT", "GLOBAL_POSITION_INT"}), 0.05)
                now = time.monotonic()
                if now - last_pass > 0.2:  # this thread was stalled itself (a loaded machine): so may the
                    awake_since = now  # others have been; judge them only on time it was awake to see them
                last_pass = now
                if msg is not None and msg.get_type() == "GLOBAL_POSITION_INT":
                    speed = float(np.linalg.norm([msg.vx, msg.vy, msg.vz])) / 100.0
                    touchdown = msg.relative_alt / 1000.0 <= options.touchdown_height and speed < 0.3
                elif msg is not None:
                    last_beat = now
                    if not _in_offboard(autopilot, msg.custom_mode):
                        raise _Abort("vehicle left offboard / guided mode (its own failsafe)")
                if (now - max(last_beat, awake_since)) * options.time_scale > options.link_timeout:
                    raise _Abort(f"link stalled: no heartbeat for {options.link_timeout:g} s")
                if (now - max(stream.last_sent, awake_since)) * options.time_scale > options.stream_timeout:
                    raise _Abort(f"setpoint stream stalled for {options.stream_timeout:g} s")
            res.completed = True
            res.landed = touchdown
            if touchdown:
                try:
                    arm(client, False)
                except MissionProtocolError as exc:
                    res.notes.append(f"landed, but could not disarm: {exc}")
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
                stream.thread.join(timeout=2.0)
                res.setpoints = stream.sent
            if client is not None:
                client.transport.close()

    with ThreadPoolExecutor(max_workers=max(1, len(vehicles)), thread_name_prefix="trajectory") as pool:
        for f in [pool.submit(one, uav, link) for uav, link in vehicles.items()]:
            f.result()
    return results


def _in_offboard(autopilot: Autopilot, custom_mode: int) -> bool:
    if autopilot == "px4":
        return (custom_mode >> 16) & 0xFF == 6
    return custom_mode == 4


class _Abort(Exception):
    """The watchdog's reason to stop streaming."""
