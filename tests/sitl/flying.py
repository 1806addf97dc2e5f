"""Flights on real SITL autopilots, judged from the vehicle's own telemetry.

``Recorder`` reads GLOBAL_POSITION_INT and HEARTBEAT on a second link of the vehicle (not the GCS's
link), stamped with the vehicle's own ``time_boot_ms`` (simulated time: honest under load, where the
GCS's wall clock is not). ``judge_mission`` / ``judge_trajectory`` are the checks of issue 12 on that
log; they return what was measured so the tests and ``bench/sitl_flight.py`` report the same figures.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil

from gcs.mavlink.fly import sample
from gcs.mavlink.geodesy import LocalFrame
from planner.model import Mission, Trajectory, UavPlan
from planner.world.world import World

AIRBORNE = 0.3  # m above home: higher counts as airborne (the PX4 estimate sits 0.4-0.8 m low on the ground)


@dataclass
class Sample:
    t: float  # the vehicle's time_boot_ms / 1000 (simulated seconds)
    lat: float
    lon: float
    rel: float  # metres above home
    armed: bool
    mode: int


@dataclass
class Recorder:
    """A thread recording one vehicle's GLOBAL_POSITION_INT (asked at ``rate_hz`` of its own time)."""

    url: str  # e.g. "udpin:127.0.0.1:14701"
    system_id: int
    rate_hz: float = 20.0
    samples: list[Sample] = field(default_factory=list)
    statustext: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._armed = False
        self._mode = 0
        self.conn: Any = mavutil.mavlink_connection(self.url, source_system=250, source_component=190)
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"recorder-{self.system_id}")
        self.thread.start()

    def _ask(self) -> None:
        self.conn.mav.command_long_send(self.system_id, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                        1e6 / self.rate_hz, 0, 0, 0, 0, 0)

    def _run(self) -> None:
        last_ask = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_ask > 1.0:
                self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0)
                if not self.samples or now - last_ask > 5.0:
                    self._ask()
                last_ask = now
            msg = self.conn.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT", "STATUSTEXT"], blocking=True,
                                       timeout=0.2)
            if msg is None or msg.get_srcSystem() != self.system_id:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self._armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self._mode = int(msg.custom_mode)
            elif kind == "STATUSTEXT":
                self.statustext.append(str(msg.text))
            elif kind == "GLOBAL_POSITION_INT":
                s = Sample(msg.time_boot_ms / 1000.0, msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt / 1000.0,
                           self._armed, self._mode)
                with self._lock:
                    if not self.samples or s.t > self.samples[-1].t:
                        self.samples.append(s)

    def latest(self) -> Sample | None:
        with self._lock:
            return self.samples[-1] if self.samples else None

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.conn.close()


@dataclass
class Flown:
    """A recorded flight in the mission's local ENU frame on the vehicle's clock."""

    t: NDArray[np.float64]
    p: NDArray[np.float64]
    airborne: NDArray[np.bool_]

    @classmethod
    def of(cls, samples: list[Sample], mission: Mission) -> Flown:
        samples = list(samples)  # a recorder may still be appending
        frame = LocalFrame.of(mission.origin)
        depot_z = mission.depot.position[2]
        t = np.array([s.t for s in samples])
        lla = np.array([[s.lat, s.lon, mission.origin.alt] for s in samples])
        p = frame.to_local(lla) if len(samples) else np.zeros((0, 3))
        p[:, 2] = np.array([s.rel for s in samples]) + depot_z
        armed = np.array([s.armed for s in samples])
        return cls(t, p, armed & (p[:, 2] - depot_z > AIRBORNE))

    def flight(self) -> tuple[int, int]:
        """Indices of the first and last airborne samples (take-off and touchdown)."""
        air = np.flatnonzero(self.airborne)
        assert len(air), "the vehicle never took off"
        return int(air[0]), int(air[-1])


def wait_landed(rec: Recorder, timeout: float, poll: float = 0.5) -> None:
    """Wall-clock wait until the vehicle took off and is disarmed / on the ground again."""
    deadline = time.monotonic() + timeout
    went_up = False
    while time.monotonic() < deadline:
        s = rec.latest()
        if s is not None:
            went_up |= s.armed and s.rel > 1.0
            if went_up and (not s.armed or s.rel < AIRBORNE * 0.5):
                time.sleep(2 * poll)
                return
        time.sleep(poll)
    raise AssertionError(f"the vehicle did not land within {timeout:.0f} s (last {rec.latest()})")


def _path_distance(points: NDArray[np.float64], path: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance of each point to the polyline ``path``."""
    best = np.full(len(points), np.inf)
    a, b = path[:-1], path[1:]
    ab = b - a
    den = np.maximum((ab * ab).sum(axis=1), 1e-12)
    for k in range(0, len(points), 256):
        q = points[k:k + 256]
        s = np.clip(((q[:, None, :] - a[None]) * ab[None]).sum(axis=2) / den[None], 0.0, 1.0)
        c = a[None] + s[..., None] * ab[None]
        best[k:k + 256] = np.linalg.norm(q[:, None, :] - c, axis=2).min(axis=1)
    return best


def judge_mission(mission: Mission, up: UavPlan, flown: Flown) -> dict[str, Any]:
    """Mission mode: tasks, deviation from the trajectory's path, clearances, duration (measured only)."""
    assert up.trajectory is not None
    traj = np.asarray(up.trajectory.position)
    i0, i1 = flown.flight()
    air = flown.p[i0:i1 + 1]
    tasks = {t.id: np.asarray(t.position) for t in mission.tasks}
    task_miss = {tid: float(np.linalg.norm(air - tasks[tid], axis=1).min()) for tid in up.tasks}
    world = World.from_mission(mission)
    clearance = world.clearance(air)
    planned = float(up.trajectory.t[-1] - up.trajectory.t[0])
    flown_s = float(flown.t[i1] - flown.t[i0])
    return {
        "planned_s": round(planned, 2),
        "flown_s": round(flown_s, 2),
        "duration_ratio": round(flown_s / planned, 4),
        "task_miss_m": {k: round(v, 2) for k, v in task_miss.items()},
        "max_deviation_m": round(float(_path_distance(air, traj).max()), 2),
        "min_clearance_m": round(float(clearance.min()), 2),  # to the real obstacles
        "margin_m": mission.safety_margin,
    }


def judge_trajectory(up: UavPlan, flown: Flown, start: float) -> dict[str, Any]:
    """Trajectory mode: distance from the planned position at every sample (``start`` = the vehicle time
    of trajectory time 0), and the duration take-off to touchdown against the plan's."""
    traj: Trajectory | None = up.trajectory
    assert traj is not None
    arrays = (np.asarray(traj.t), np.asarray(traj.position), np.asarray(traj.velocity))
    i0, i1 = flown.flight()
    err = []
    for k in range(i0, i1 + 1):
        tau = flown.t[k] - start
        want, _ = sample(arrays, tau)
        err.append(float(np.linalg.norm(flown.p[k] - want)))
    planned = float(traj.t[-1] - traj.t[0])
    flown_s = float(flown.t[i1] - flown.t[i0])
    worst = int(np.argmax(err))
    return {
        "planned_s": round(planned, 2),
        "flown_s": round(flown_s, 2),
        "duration_ratio": round(flown_s / planned, 4),
        "max_error_m": round(err[worst], 2),
        "max_error_at_s": round(float(flown.t[i0 + worst] - start), 2),
    }


def sitl_dirs() -> tuple[Path | None, Path | None]:
    """The builds from ARDUPILOT_SITL / PX4_SITL (None where unset)."""
    a, p = os.environ.get("ARDUPILOT_SITL"), os.environ.get("PX4_SITL")
    return (Path(a) if a else None), (Path(p) if p else None)
