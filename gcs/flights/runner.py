"""Flights: a synchronised start on one clock, monitoring from the vehicles' own telemetry, abort, resume.

``FlightRunner`` (one per service) holds every flight this replica owns, renews their leases and, on
start, takes over the active flights of a dead or expired replica (``resume``): it only monitors them,
it never arms a vehicle or starts a mission again. A ``MissionFlight`` runs one flight in mission mode:
each vehicle's uploaded mission is started at its planned departure (mission time ``t0 + delay``), then
a monitor loop follows every vehicle through the hub's shared links: tasks reached (position within
``task_radius``), delay against the plan, ETA to the depot, lost links, landing; the state machine and
the tracks are written to the store as they change.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from gcs.flights.replanner import Replanner, replan_here
from gcs.flights.report import flight_report, planned_arrivals
from gcs.flights.settings import FlightSettings
from gcs.flights.store import FlightRecord, FlightStore, Sample
from gcs.jsontypes import JsonObject
from gcs.mavlink import fly
from gcs.mavlink.builder import BuildOptions, MissionBuildError, build_mission
from gcs.mavlink.geodesy import LocalFrame, to_e7
from gcs.mavlink.items import Autopilot
from gcs.mavlink.protocol import LinkTiming, MissionClient, MissionProtocolError
from gcs.replica import lost_leases
from gcs.vehicles.hub import SharedLink, Tap, VehicleHub
from gcs.vehicles.state import LiveState
from planner.model import Mission, Plan, UavPlan

if TYPE_CHECKING:
    from planner.replan import Replan
    from planner.replan import VehicleState as PlanState

log = logging.getLogger("gcs.flights")

AbortAction = Literal["rtl", "land", "hold"]
# the vehicle's mode names (gcs.vehicles.state.mode_name) that confirm an abort action
CONFIRMS: dict[str, tuple[str, ...]] = {"rtl": ("rtl", "smart_rtl", "land"), "land": ("land",),
                                        "hold": ("hold", "loiter", "brake")}
FINAL_PHASES = ("landed", "lost", "not_started", "failed")
REST_SPEED = 0.5  # m/s: a holding vehicle slower than this is at rest where it holds


@dataclass
class VehicleFlight:
    """One vehicle's part of a flight, as persisted in ``flights.vehicles``."""

    uav: str
    vehicle: str
    autopilot: Autopilot
    phase: str = "waiting"  # waiting | started | airborne | aborting | landed | lost | not_started | failed
    departure: float = 0.0  # mission clock, s
    planned_end: float = 0.0
    tasks: list[str] = field(default_factory=list)
    reached: dict[str, float] = field(default_factory=dict)  # task -> mission time reached
    delay: float | None = None  # s behind the plan at the last task reached (negative: early)
    eta: float | None = None  # mission time expected back at the depot
    abort: str | None = None  # the action asked for, and whether the vehicle's mode confirmed it
    abort_confirmed: bool = False
    mode: str | None = None
    armed: bool | None = None
    battery: float | None = None
    mission_seq: int | None = None
    position: list[float] | None = None  # local ENU
    error: str | None = None
    notes: list[str] = field(default_factory=list)
    airborne_seen: bool = False
    started_at: float | None = None  # mission time the start command was accepted

    def as_dict(self) -> JsonObject:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> VehicleFlight:  # Any: the flights.vehicles JSON column
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})


class MissionFlight:
    """One flight in mission mode: start (unless resumed), monitor until every vehicle is down, report."""

    SWITCHED = "verified"  # what _switch answers for a vehicle now on its re-planned route

    def __init__(self, record: FlightRecord, plan: Plan, mission: Mission, hub: VehicleHub, fstore: FlightStore,
                 settings: FlightSettings, owner: str, resumed: bool = False,
                 on_end: Callable[[str], None] | None = None) -> None:
        self.id = record.id
        self.record = record
        self.plan, self.mission = plan, mission
        self.hub, self.fstore, self.settings, self.owner = hub, fstore, settings, owner
        self.resumed = resumed
        self.time_scale = record.time_scale
        self.t0 = record.t0
        self.frame = LocalFrame.of(mission.origin)
        self.ground = float(mission.depot.position[2])
        self.vehicles = {u: VehicleFlight.from_dict(v) for u, v in record.vehicles.items()}
        self.plans: dict[str, UavPlan] = {u.uav: u for u in plan.uavs}
        self.record_plan = plan  # the plan the report compares with (the original; re-plans are listed)
        self.task_pos = {t.id: np.asarray(t.position, dtype=np.float64) for t in mission.tasks}
        self.arrivals = {u: planned_arrivals(p.trajectory, mission, p.tasks) for u, p in self.plans.items()
                         if p.trajectory is not None}
        self.task_seq = {u: self._task_items(u, v.autopilot, record.request.get("speeds", "mean"))
                         for u, v in self.vehicles.items()}
        self.lock = threading.RLock()
        self.stop = threading.Event()
        self.state = record.state
        self._on_end = on_end or (lambda _: None)
        self._thread = threading.Thread(target=self._run, name=f"flight-{self.id[:8]}", daemon=True)
        self._samples: list[Sample] = []
        self._last_sample: dict[str, float] = {}
        self._lost_reported: set[str] = set()
        self._taps: dict[str, Tap] = {}
        asked = record.request.get("replan")
        self.replan_enabled = settings.replan if asked is None else bool(asked)
        self.speeds = str(record.request.get("speeds", "mean"))
        path_dir = record.request.get("path_db_dir")
        self.path_dir: str | None = str(path_dir) if path_dir else None
        self.replans: list[JsonObject] = []
        self._replan_lock = threading.Lock()
        self._dropped: set[str] = set()
        self._worker: Replanner | None = None  # the re-plans' process, started with the flight
        self._pending: list[tuple[set[str], str, float]] = []  # drops waiting for the re-plan worker's next round
        self._replanning = False
        self._seq_guard: dict[str, int] = {}  # uav -> the first item of its new mission, until it reports it
        self._frozen: float | None = None  # the mission time the clock stands at while the fleet holds
        self._paused = 0.0  # mission seconds the clock stood still (the fleet holding for re-plans)
        self._frozen_wall = 0.0
        self._holding = False  # the fleet holds for a re-plan: no departure starts meanwhile

    def _task_items(self, uav: str, autopilot: Autopilot, speeds: str) -> dict[str, int]:
        """Task id -> the seq of its mission item (the built mission the checks verified on the vehicle)."""
        up = self.plans.get(uav)
        if up is None or up.trajectory is None:
            return {}
        try:
            built = build_mission(up, self.mission, autopilot, BuildOptions(speeds=speeds))  # type: ignore[arg-type]
        except MissionBuildError:
            return {}
        out: dict[str, int] = {}
        seq0 = 0
        for tid in up.tasks:
            g = self.frame.to_geodetic(self.task_pos[tid])
            for item in built.items[seq0:]:
                lat, lon = to_e7(float(g[0])), to_e7(float(g[1]))
                if item.command == 16 and abs(item.x - lat) <= 5 and abs(item.y - lon) <= 5:
                    out[tid] = seq0 = item.seq
                    break
        return out

    # -- the clock --
    def mission_time(self, wall: float | None = None) -> float:
        """Seconds on the plan's clock; it stands still while the fleet holds for a re-plan (``_freeze``)."""
        if self.t0 is None:
            return 0.0
        if self._frozen is not None:
            return self._frozen
        return ((wall or time.time()) - self.t0) * self.time_scale

    def _freeze(self) -> None:
        """Stop the mission clock: every vehicle is holding (or waiting for its departure)."""
        with self.lock:
            self._frozen = self.mission_time()
            self._frozen_wall = time.time()

    def _thaw(self) -> None:
        """Run the clock again from where it stood (t0 moved on by the hold, and stored: a restart resumes it)."""
        with self.lock:
            if self._frozen is None or self.t0 is None:
                return
            held = time.time() - self._frozen_wall
            self.t0 += held
            self._paused += held * self.time_scale
            self._frozen = None
        self._persist(t0=self.t0)

    def start(self) -> MissionFlight:
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def _link(self, uav: str) -> SharedLink | None:
        return self.hub.link(self.vehicles[uav].vehicle)

    def _event(self, uav: str | None, kind: str, message: str) -> None:
        log.info("flight %s %s %s: %s", self.id[:8], uav or "-", kind, message)
        with contextlib.suppress(Exception):
            self.fstore.add_event(self.id, uav, kind, message)

    def _persist(self, **extra: Any) -> None:  # Any: values of FlightRow's columns, by column name
        with self.lock:
            vehicles = {u: v.as_dict() for u, v in self.vehicles.items()}
        if not self.fstore.update(self.id, owner=self.owner, vehicles=vehicles, state=self.state, **extra):
            log.warning("flight %s: lease lost to another replica; this one stops monitoring", self.id)
            self.stop.set()

    # -- the run --
    def _run(self) -> None:
        try:
            if self.replan_enabled and self.settings.replan_worker:
                self._worker = Replanner()
            if not self.resumed:
                self._start_all()
            else:
                self._event(None, "resumed", f"monitoring resumed by {self.owner} (nothing re-armed or restarted)"
                            + ("; the setpoint streams ended with the service that sent them: the vehicles are on "
                               "their own offboard-loss failsafe" if self.record.mode == "trajectory" else ""))
                for v in self.vehicles.values():
                    if v.phase == "waiting":
                        v.phase = "not_started"
                        v.notes.append("not started: the service restarted before this vehicle's departure")
            self._monitor()
        except Exception as exc:  # a bug must end the flight visibly, never silently
            log.exception("flight %s failed", self.id)
            self.state = "failed"
            self._persist(reason=f"internal error: {exc!r}", finished_at=time.time())
        finally:
            if self._worker is not None:
                self._worker.close()
            self._on_end(self.id)

    def _start_all(self) -> None:
        """Navigation parameters first (in parallel), then each vehicle at t0 + its departure delay."""
        clients: dict[str, MissionClient] = {}

        def prepare(uav: str) -> None:
            v = self.vehicles[uav]
            link = self._link(uav)
            if link is None:
                v.phase, v.error = "failed", "no link"
                return
            client = MissionClient(link.tap(), link.entry.spec.system_id, 1, LinkTiming())
            try:
                v.notes += fly.set_navigation(client, self.mission, uav, v.autopilot)
            except MissionProtocolError as exc:
                v.phase, v.error = "failed", f"navigation parameters: {exc}"
                client.transport.close()
                return
            clients[uav] = client

        fly.in_threads(prepare, list(self.vehicles))
        self.t0 = time.time() + 1.0
        self.state = "flying"
        self._persist(t0=self.t0)

        def go(uav: str) -> None:
            v = self.vehicles[uav]
            client = clients[uav]
            try:
                while not self.stop.is_set() and v.abort is None and (self._holding or
                                                                       self.mission_time() < v.departure):
                    time.sleep(0.05 if self._holding else
                               min(0.05, max(0.0, (v.departure - self.mission_time()) / self.time_scale)))
                if self.stop.is_set() or v.abort is not None:
                    v.phase = "not_started"
                    v.notes.append("not started: aborted before its departure")
                    return
                fly.start_mission(client, v.autopilot)
                with self.lock:
                    v.phase, v.started_at = "started", round(self.mission_time(), 2)
                self._event(uav, "started", f"mission started at mission time {self.mission_time():.1f} s "
                            f"(planned {v.departure:.1f} s)")
            except MissionProtocolError as exc:
                v.phase, v.error = "failed", f"start: {exc}"
                self._event(uav, "start_failed", str(exc))
            finally:
                client.transport.close()

        for uav in clients:
            threading.Thread(target=go, args=(uav,), name=f"start-{uav}", daemon=True).start()

    def _monitor(self) -> None:
        last_persist = 0.0
        while not self.stop.is_set():
            now = time.time()
            tau = self.mission_time(now)
            with self.lock:
                self._take_reports(now)
                for uav, v in self.vehicles.items():
                    self._observe(uav, v, tau, now)
                done = (all(v.phase in FINAL_PHASES for v in self.vehicles.values()) and not self._replanning
                        and not self._replan_lock.locked())
            if now - last_persist >= 1.0 or done:
                last_persist = now
                self._flush()
                self._persist()
            if done:
                self._finish()
                break
            time.sleep(0.1)
        for tap in self._taps.values():
            tap.close()

    def _take_reports(self, now: float) -> None:
        """What the flight's own senders reported since the last pass (none in mission mode)."""

    def _observe(self, uav: str, v: VehicleFlight, tau: float, now: float) -> None:
        """One pass over one vehicle: its positions since the last pass, its link, then its own state."""
        link = self._link(uav)
        if link is None or v.phase in ("landed", "not_started", "failed"):
            return
        tap = self._taps.get(uav)
        if tap is None:
            tap = self._taps[uav] = link.tap()
        for msg in iter(lambda: tap.recv(0.0), None):  # every position the vehicle sent since the last pass
            if msg.get_type() == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == link.entry.spec.system_id:
                self._position(uav, v, msg, now)
        st = link.snapshot()
        if not self._heard(uav, v, link, st, tau, now):
            return
        v.mode, v.armed, v.battery, v.mission_seq = st.mode, st.armed, st.battery_remaining, st.mission_seq
        self._battery(uav, v, st)
        self._progress(uav, v, st, tau)
        if st.armed and st.position is not None and st.position.relative_alt > self.settings.landed_height:
            if v.phase == "started":
                v.phase = "airborne"
            v.airborne_seen = True
        if v.abort is not None and not v.abort_confirmed and st.mode in CONFIRMS[v.abort]:
            v.abort_confirmed = True
            self._event(uav, "abort_confirmed", f"the vehicle reports mode {st.mode}")
        # disarmed after its start: down (once seen in the air, or after a restart that missed the flight, or
        # long enough after the start that it is not the moment between MISSION_START and arming)
        settled = v.airborne_seen or self.resumed or (v.started_at is not None and tau - v.started_at > 10.0)
        if v.phase in ("started", "airborne", "aborting") and settled and st.armed is False:
            v.phase = "landed"
            self._event(uav, "landed", f"disarmed on the ground at mission time {tau:.1f} s")

    def _heard(self, uav: str, v: VehicleFlight, link: SharedLink, st: LiveState, tau: float, now: float) -> bool:
        """Whether the link is up: a vehicle silent for ``lost_after`` is lost (and dropped); one heard again is
        followed again (and sent home if its tasks were re-planned onto the others meanwhile)."""
        if not st.connected(now, self.settings.lost_after):
            if st.last_heartbeat is None and now - (link.opened_at or now) < max(10.0, 3 * self.settings.lost_after):
                return False  # a link just (re)opened, after a restart: not heard yet is not lost yet
            if v.phase in ("started", "airborne", "aborting") and uav not in self._lost_reported:
                self._lost_reported.add(uav)
                v.notes.append(f"link lost at mission time {tau:.1f} s: left to the vehicle's own failsafe")
                self._event(uav, "lost", f"no HEARTBEAT for {self.settings.lost_after:g} s; action: "
                            f"{self.settings.on_lost} (the vehicle's own failsafe)")
                v.phase = "lost"
                self._drop({uav}, "link lost")
            return False
        if v.phase == "lost":  # it came back: follow it again
            self._lost_reported.discard(uav)
            v.phase = "airborne" if st.armed else "landed"
            self._event(uav, "link_back", "HEARTBEAT again")
            if uav in self._dropped and st.armed and v.abort is None:
                v.abort = "rtl"
                threading.Thread(target=self._recall, args=(uav, link), daemon=True).start()
        return True

    def _battery(self, uav: str, v: VehicleFlight, st: LiveState) -> None:
        """Below its battery reserve in the air: RTL, and its tasks re-planned (when re-planning is on)."""
        if (st.battery_remaining is not None and st.battery_remaining < self.settings.battery_reserve
                and v.phase == "airborne" and v.abort is None and self.replan_enabled):
            self._event(uav, "battery_low", f"battery {st.battery_remaining:.0f} % below the reserve "
                        f"{self.settings.battery_reserve:g} %: RTL and re-plan its tasks")
            threading.Thread(target=self.abort, args=({uav}, "rtl", True), daemon=True).start()

    def _progress(self, uav: str, v: VehicleFlight, st: LiveState, tau: float) -> None:
        """Tasks passed by the vehicle's mission progress (its current item past the task's item). Right after a
        switch the vehicle may still report its old mission's item: ignored until it reports the new one."""
        guard = self._seq_guard.get(uav)
        if guard is not None and st.mission_seq is not None and st.mission_seq <= guard:
            del self._seq_guard[uav]
        if st.mission_seq is None or st.mission_seq <= 0 or uav in self._seq_guard \
                or v.phase not in ("started", "airborne", "aborting"):
            return
        for tid, seq in self.task_seq.get(uav, {}).items():
            if tid not in v.reached and seq < st.mission_seq and self._counted(uav, v, tid):
                v.reached[tid] = round(tau, 2)
                v.notes.append(f"{tid}: counted reached by the vehicle's mission progress (current item "
                               f"{st.mission_seq} past its item {seq}), not seen by position")
                self._event(uav, "task_passed", f"{tid} passed (mission item {st.mission_seq} > {seq})")

    def _counted(self, uav: str, v: VehicleFlight, tid: str) -> bool:
        """Whether ``uav`` reaching ``tid`` counts: not when another vehicle reached it first (each task is counted
        once, for the first vehicle there; a later pass is noted, not counted)."""
        first = next((u for u, o in self.vehicles.items() if u != uav and tid in o.reached), None)
        if first is None:
            return True
        note = f"{tid}: passed again, already reached by {first} (not counted twice)"
        if note not in v.notes:
            v.notes.append(note)
        return False

    def _position(self, uav: str, v: VehicleFlight,
                  msg: Any, now: float) -> None:  # Any: a pymavlink GLOBAL_POSITION_INT (pymavlink is untyped)
        """One GLOBAL_POSITION_INT: the track (at ``sample_hz`` of mission time) and the tasks it reaches."""
        lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0
        p = self.frame.to_local(np.asarray([lat, lon, alt], dtype=np.float64))
        v.position = [round(float(c), 2) for c in p]
        tau = self.mission_time(now)
        st = self._link(uav)
        snap = st.snapshot() if st is not None else None
        self._track(uav, tau, lat, lon, alt, p, snap.mode if snap else None, snap.armed if snap else None)
        self._tasks(uav, v, p, tau)

    def _track(self, uav: str, tau: float, lat: float, lon: float, alt: float, p: NDArray[np.float64],
               mode: str | None, armed: bool | None) -> None:
        if tau - self._last_sample.get(uav, -1e9) < 1.0 / self.settings.sample_hz:
            return
        self._last_sample[uav] = tau
        self._samples.append(Sample(uav, round(tau, 3), lat, lon, alt, float(p[0]), float(p[1]), float(p[2]),
                                    mode, armed))

    def _tasks(self, uav: str, v: VehicleFlight, p: NDArray[np.float64], tau: float) -> None:
        for tid in v.tasks:
            if tid in v.reached:
                continue
            if float(np.linalg.norm(p - self.task_pos[tid])) <= self.settings.task_radius \
                    and self._counted(uav, v, tid):
                v.reached[tid] = round(tau, 2)
                planned = self.arrivals.get(uav, {}).get(tid)
                if planned is not None:
                    v.delay = round(tau - planned, 2)
                    v.eta = round(v.planned_end + v.delay, 2)
                self._event(uav, "task_reached", f"{tid} at mission time {tau:.1f} s"
                            + (f" ({v.delay:+.1f} s against the plan)" if v.delay is not None else ""))

    def _flush(self) -> None:
        samples, self._samples = self._samples, []
        try:
            self.fstore.add_samples(self.id, samples)
        except Exception:
            log.exception("flight %s: %d samples not stored", self.id, len(samples))

    def _finish(self) -> None:
        aborted = any(v.abort for v in self.vehicles.values())
        lost = [u for u, v in self.vehicles.items() if v.phase == "lost"]
        served = {t for v in self.vehicles.values() for t in v.reached}
        planned = {t for u in self.record_plan.uavs if u.uav in self.vehicles for t in u.tasks}
        unplaceable = {u["task"] for r in self.replans for u in r.get("unplaceable", [])}
        missing = sorted(planned - served - unplaceable)  # neither flown nor reported unplaceable: never "done"
        failed = any(v.phase == "failed" for v in self.vehicles.values()) or (lost and not planned <= served) or \
            bool(self._dropped and missing)
        self.state = "aborted" if aborted and not self._dropped else ("failed" if failed else "done")
        reasons = []
        if lost:
            reasons.append(f"link lost to {', '.join(sorted(lost))} (left to their own failsafe)")
        if self._dropped and missing:
            reasons.append(f"{len(missing)} planned task(s) neither reached nor reported unplaceable: "
                           f"{', '.join(missing)}")
        reason = "; ".join(reasons) or None
        report = self.report()
        self._persist(report=report, finished_at=time.time(), reason=reason)
        self._event(None, "finished", f"flight {self.state}")

    def report(self) -> JsonObject:
        samples = [s for _, s in self.fstore.samples(self.id)]
        with self.lock:
            reached = {u: dict(v.reached) for u, v in self.vehicles.items()}
        out = flight_report(self.record_plan, self.mission, samples, reached)
        out["unreached"] = {u: [t for t in v.tasks if t not in v.reached] for u, v in self.vehicles.items()
                            if u not in self._dropped}
        out["dropped"] = {u: [t for t in v.tasks if t not in v.reached] for u, v in self.vehicles.items()
                          if u in self._dropped}
        out["replans"] = list(self.replans)
        return out

    # -- operator actions --
    def abort(self, uavs: set[str] | None, action: AbortAction, replan: bool = False) -> dict[str, str]:
        """RTL or LAND now for ``uavs`` (all when None); the confirmation comes from the vehicles' modes.
        ``replan``: their unserved tasks are re-planned onto the vehicles still flying."""
        targets = sorted(uavs if uavs is not None else self.vehicles)
        out: dict[str, str] = {}
        with self.lock:
            self.state = "aborting" if self.state in ("starting", "flying") else self.state
            for uav in targets:
                self.vehicles[uav].abort = action

        def one(uav: str) -> None:
            v = self.vehicles[uav]
            if v.phase in ("waiting", "not_started"):
                out[uav] = "not started: stays on the ground"
                v.phase = "not_started"
                return
            link = self._link(uav)
            if link is None or not link.connected:
                out[uav] = "no link: the command could not be sent (the vehicle's own failsafe applies)"
                return
            out[uav] = self._command_abort(uav, link, action)
            self._event(uav, "abort", out[uav])
            deadline = time.time() + self.settings.abort_timeout
            while time.time() < deadline:
                st = link.snapshot()
                if st.mode in CONFIRMS[action]:
                    v.abort_confirmed = True
                    out[uav] += f"; confirmed (mode {st.mode})"
                    return
                time.sleep(0.1)
            out[uav] += f"; NOT confirmed within {self.settings.abort_timeout:g} s (mode {link.snapshot().mode})"

        fly.in_threads(one, targets)
        self._persist()
        if replan and uavs is not None:
            self._drop(set(targets), f"aborted ({action})")
        return out

    def _recall(self, uav: str, link: SharedLink) -> None:
        """A dropped vehicle heard again in the air: its tasks are on the others' routes now, and their
        deconfliction left it out, so it is sent home (RTL) rather than left to fly its old route."""
        out = self._command_abort(uav, link, "rtl")
        self._event(uav, "recalled", f"link back after its tasks were re-planned onto the others: {out}")

    def _command_abort(self, uav: str, link: SharedLink, action: AbortAction) -> str:
        """Mission mode: the vehicle switched to ``action`` by MAV_CMD_DO_SET_MODE on its shared link."""
        v = self.vehicles[uav]
        out = self._command_mode(uav, action)
        if out == f"{action} accepted" and v.phase != "landed":
            v.phase = "aborting"
        return out

    # -- re-planning (planner.replan) --
    def _drop(self, uavs: set[str], why: str) -> None:
        """Re-plan the unserved tasks of vehicles that dropped out, when enabled: in one worker thread, which
        takes every drop that arrives while it re-plans into its next round (never a queue of stale re-plans)."""
        if not self.replan_enabled:
            return
        with self.lock:
            new = uavs - self._dropped
            if not new:
                return
            self._dropped |= new
            self._pending.append((new, why, time.monotonic()))
            if self._replanning:
                return
            self._replanning = True
        threading.Thread(target=self._replan_rounds, name=f"replan-{self.id[:8]}", daemon=True).start()

    def _replan_rounds(self) -> None:
        while True:
            with self.lock:
                if not self._pending:
                    self._replanning = False
                    return
                pending, self._pending = self._pending, []
            new = set().union(*(p[0] for p in pending))
            self._replan(new, "; ".join(dict.fromkeys(p[1] for p in pending)), min(p[2] for p in pending))

    def replan_now(self, dropped: set[str], why: str) -> JsonObject:
        """Re-plan synchronously (the bench and tests); returns the re-plan's record."""
        with self.lock:
            new = dropped - self._dropped
            self._dropped |= dropped
        return self._replan(new, why, time.monotonic())

    def _states_for_replan(self, dropped: set[str]) -> tuple[float, dict[str, PlanState]]:
        """Mission time of the re-plan and every vehicle's state then (mission mode: as they report it now,
        holding where they are, the clock stopped)."""
        tau = self.mission_time()
        return tau, self._synchronised(self._states(dropped, tau), dropped)

    def _states(self, dropped: set[str], tau: float) -> dict[str, PlanState]:
        """The planner's view of every vehicle still flying and of every dropped one. A dropped vehicle is
        always there (where it was last seen, else the depot): its ``remaining`` are the tasks it leaves. A task
        any vehicle reached is served for all (never re-assigned); ``plan_time`` is where on its plan each one is."""
        from planner.replan import VehicleState as PlanState

        fleet = {u.id: u for u in self.mission.fleet}
        depot = tuple(float(c) for c in self.mission.depot.position)
        out: dict[str, PlanState] = {}
        with self.lock:
            served = frozenset(t for v in self.vehicles.values() for t in v.reached)
            for uav, v in self.vehicles.items():
                own = fleet.get(uav)
                if own is None:
                    continue
                if uav not in dropped and (v.position is None or v.phase not in ("started", "airborne")):
                    continue
                p = v.position or list(depot)
                left = own.endurance - max(0.0, tau - v.departure) - self._paused
                if v.battery is not None:
                    left = min(left, own.endurance * max(0.0, v.battery - self.settings.battery_reserve) / 100.0)
                remaining = tuple(t for t in v.tasks if t not in served)
                out[uav] = PlanState(uav, (p[0], p[1], p[2]), tau, max(0.0, left), served, remaining,
                                     plan_time=None if uav in dropped else self._plan_time(uav, p, tau))
        return out

    def _synchronised(self, states: dict[str, PlanState], dropped: set[str]) -> dict[str, PlanState]:
        """Each vehicle still flying holds until it is as late on its plan as the latest one (``hold``): the
        unchanged ones then fly the rest of the plan on one clock again, their plan's separation with it."""
        late = {u: st.time - st.plan_time for u, st in states.items() if u not in dropped and st.plan_time is not None}
        worst = max(late.values(), default=0.0)
        return {u: replace(st, hold=worst - late[u]) if u in late else st for u, st in states.items()}

    def _plan_time(self, uav: str, p: list[float], tau: float) -> float | None:
        """The time on the vehicle's plan of the planned point nearest its position (after its last task
        reached; of equally near points the one nearest ``tau``): a vehicle in mission mode keeps its
        route, not the plan's clock, so its delay is measured where it is."""
        up = self.plans.get(uav)
        if up is None or up.trajectory is None or len(up.trajectory.t) < 2:
            return None
        ts = np.asarray(up.trajectory.t)
        pos = np.asarray(up.trajectory.position)
        arrivals = self.arrivals.get(uav, {})
        after = max((arrivals[t] for t in self.vehicles[uav].reached if t in arrivals), default=float(ts[0]))
        window = ts >= after - 1e-9
        if not window.any():
            return None
        d = np.linalg.norm(pos[window] - np.asarray(p, dtype=np.float64), axis=1)
        near = np.flatnonzero(d <= float(d.min()) + 2.0)
        return float(ts[window][near[np.argmin(np.abs(ts[window][near] - tau))]])

    def _replan(self, new: set[str], why: str, since: float) -> JsonObject:
        """One re-plan: every dropped vehicle out, the unserved tasks of the ``new`` ones re-placed; the fleet
        holding meanwhile (mission mode); each changed vehicle switched; every task left unflown reported."""
        with self._replan_lock:
            record, before = self._replan_record(new, why)
            held = self._hold_fleet(set(record["dropped"]))
            try:
                result = self._plan_replan(record, since)
            except Exception as exc:
                log.exception("flight %s: re-plan failed", self.id)
                self._release(held, None, {})
                return self._replan_failed(record, exc)
            uploads = self._switch_changed(result, set(record["dropped"]))
            record["uploads"] = uploads
            record["verified_s"] = round(time.monotonic() - since, 3)
            self._release(held, result, uploads, record.get("holds"))
            self._account(record, result, uploads, before, why)
            self.replans.append(record)
            self._persist(plan=self.plan.model_dump_json())
            ok = all(s == self.SWITCHED for s in uploads.values())
            self._event(None, "replanned" if ok else "replan_incomplete",
                        f"{why}: {record['dropped']} dropped; reassigned {record['reassigned']}; unplaceable "
                        f"{[u['task'] for u in record['unplaceable']]}; {self.SWITCHED} on "
                        f"{sorted(u for u, s in uploads.items() if s == self.SWITCHED)} in "
                        f"{record['verified_s']:.2f} s")
            return record

    def _replan_record(self, new: set[str], why: str) -> tuple[JsonObject, set[str]]:
        """The re-plan's record as it starts (who dropped, what they leave) and the tasks unserved before it."""
        with self.lock:
            dropped = set(self._dropped)
            before = self._unserved(dropped - new)
            orphaned = sorted({t for u in new for t in self.vehicles[u].tasks if t not in self.vehicles[u].reached})
        return {"at": round(self.mission_time(), 2), "why": why, "dropped": sorted(dropped),
                "newly_dropped": sorted(new), "orphaned": orphaned}, before

    def _plan_replan(self, record: JsonObject, since: float) -> Replan:
        """``planner.replan`` from the vehicles' states (in the worker once warm); the record gets its times."""
        from planner.replan import ReplanOptions

        dropped = set(record["dropped"])
        tau, states = self._states_for_replan(dropped)
        record["at"] = round(tau, 2)
        record["holds"] = {u: round(st.hold, 2) for u, st in states.items() if st.hold > 0}
        options = ReplanOptions(timing_tolerance=self._timing_tolerance())
        if self._worker is not None:
            result, cpu = self._worker.replan(self.mission, self.plan, states, dropped, self.path_dir, options)
        else:
            result, cpu = replan_here(self.mission, self.plan, states, dropped, self.path_dir, options)
        record.update(planned_s=round(time.monotonic() - since, 3), timings=dict(result.timings),
                      changed=list(result.changed), cpu_s=round(cpu, 3))
        return result

    def _timing_tolerance(self) -> float:
        """Mission mode: the vehicles fly their routes at the mission's speeds, not the plan's clock."""
        return self.settings.replan_timing_tolerance

    def _replan_failed(self, record: JsonObject, exc: Exception) -> JsonObject:
        record["error"] = f"re-plan failed: {exc}"
        record["unplaceable"] = [{"task": t, "reason": record["error"]} for t in record["orphaned"]]
        self._event(None, "replan_failed", record["error"])
        self.replans.append(record)
        return record

    def _switch_changed(self, result: Replan, dropped: set[str]) -> dict[str, str]:
        """Every changed vehicle still flying switched to its new route (retried ``switch_attempts`` times)."""
        new_plans = {u.uav: u for u in result.plan.uavs}
        uploads: dict[str, str] = {}

        def send(uav: str) -> None:
            phase = self.vehicles[uav].phase
            if phase not in ("started", "airborne"):  # landed (or going home) while the re-plan was made
                uploads[uav] = f"not switched: the vehicle is {phase} (a flight never re-arms a vehicle)"
                return
            status = self._switch_retried(uav, new_plans[uav])
            if status == self.SWITCHED and self.vehicles[uav].phase == "landed":
                status = "switched, but the vehicle had landed: its new route is not flown (never re-armed)"
            uploads[uav] = status

        fly.in_threads(send, [u for u in result.changed if u in self.vehicles and u not in dropped])
        return uploads

    def _switch_retried(self, uav: str, up: UavPlan) -> str:
        """``_switch``, again after a failure of the link (not after a refusal), ``switch_attempts`` times at most."""
        attempts = self.settings.switch_attempts
        failures: list[str] = []
        for k in range(attempts):
            status = self._switch(uav, up)
            if status == self.SWITCHED:
                if failures:
                    self._event(uav, "switch_retried", f"verified at attempt {k + 1}; before: {'; '.join(failures)}")
                return status
            failures.append(status)
            if status.startswith(("refused", "no trajectory", "not spliced", "no setpoint")):
                break
        return failures[-1] + (f" (after {len(failures)} attempts)" if len(failures) > 1 else "")

    def _account(self, record: JsonObject, result: Replan, uploads: Mapping[str, str], before: set[str],
                 why: str) -> None:
        """The re-plan taken as flown, and in the record: what moved onto a switched vehicle, what nobody flies."""
        dropped = set(record["dropped"])
        with self.lock:
            self._take_replan(result.plan, uploads, dropped, why)
            flown = {t for u, v in self.vehicles.items() if u not in dropped for t in v.tasks}
            unplaced = self._unplaced(before - flown, result, uploads)
            for uav in dropped:  # what a dropped vehicle leaves: the tasks it reached, and the ones nobody took
                v = self.vehicles[uav]
                v.tasks = [t for t in v.tasks if t in v.reached or t not in flown]
        record["reassigned"] = {t: u for t, u in result.reassigned.items() if uploads.get(u) == self.SWITCHED}
        record["unplaceable"] = [{"task": t, "reason": r} for t, r in sorted(unplaced.items())]

    # -- the fleet holding while it re-plans (mission mode) --
    def _hold_fleet(self, dropped: set[str]) -> list[str]:
        """Every vehicle still flying its mission holds where it is and the mission clock stops, so the re-plan
        starts from where the vehicles are, at rest, and stays true however long it takes (docs/replanning.md)."""
        with self.lock:
            flying = [u for u, v in self.vehicles.items()
                      if u not in dropped and v.phase in ("started", "airborne") and v.abort is None]
            self._holding = True
        answers: dict[str, str] = {}
        fly.in_threads(lambda u: answers.__setitem__(u, self._command_mode(u, "hold")), flying)
        held = [u for u in flying if answers[u] == "hold accepted"]
        for u in flying:
            if u not in held:
                self._event(u, "hold_refused", answers[u])
        self._await_rest(held)
        self._freeze()
        return held

    def _await_rest(self, uavs: list[str]) -> None:
        """Until every holding vehicle reports its hold mode and (nearly) no speed, ``abort_timeout`` at most."""
        deadline = time.time() + self.settings.abort_timeout
        while time.time() < deadline:
            still = []
            for u in uavs:
                link = self._link(u)
                st = link.snapshot() if link is not None else None
                if st is not None and (st.mode not in CONFIRMS["hold"] or st.position is None
                                       or float(np.linalg.norm(st.position.velocity)) > REST_SPEED):
                    still.append(u)
            if not still:
                return
            time.sleep(0.05)

    def _release(self, held: list[str], result: Replan | None, uploads: Mapping[str, str],
                 holds: Mapping[str, float] | None = None) -> None:
        """The clock runs again; every held vehicle goes on with its mission: an unchanged one after its ``hold``
        (as late on its plan as the latest), a switched one at its new departure (the re-plan's wait where it
        is, flown here by the clock)."""
        holds = holds or {}
        start = self.mission_time()
        self._thaw()
        new = {u.uav: u for u in result.plan.uavs} if result is not None else {}
        service = {t.id: t.service_time for t in self.mission.tasks}
        with self.lock:
            self._holding = False

        def go(uav: str) -> None:
            up = new.get(uav)
            if self.vehicles[uav].abort is not None:
                return  # aborted while it held: the abort stands
            at = start + holds.get(uav, 0.0)
            if up is not None and uploads.get(uav) == self.SWITCHED:
                first = up.legs[0].from_ if up.legs else ""
                at = up.departure_delay - service.get(first, 0.0)  # a task it is at: its mission holds there
            while not self.stop.is_set() and self.mission_time() < at:
                time.sleep(0.05)
            out = self._command_mode(uav, "mission") if self.vehicles[uav].abort is None else "aborted"
            if out not in ("mission accepted", "aborted"):
                self._event(uav, "resume_refused", out)

        for uav in held:
            threading.Thread(target=go, args=(uav,), name=f"release-{uav}", daemon=True).start()

    def _command_mode(self, uav: str, mode: AbortAction | Literal["mission"]) -> str:
        """MAV_CMD_DO_SET_MODE on the vehicle's shared link: '<mode> accepted' or why not."""
        link = self._link(uav)
        if link is None:
            return f"{mode}: no link"
        client = MissionClient(link.tap(), link.entry.spec.system_id, 1, LinkTiming(timeout=1.0, retries=3))
        try:
            fly.set_mode(client, self.vehicles[uav].autopilot, mode)
            return f"{mode} accepted"
        except MissionProtocolError as exc:
            return f"{mode} refused: {exc}"
        finally:
            client.transport.close()

    def _unserved(self, left_before: set[str]) -> set[str]:
        """Every task a vehicle is responsible for and has not reached, but for what the vehicles dropped in an
        earlier re-plan left (reported then; a later re-plan may still place them)."""
        return {t for u, v in self.vehicles.items() if u not in left_before for t in v.tasks if t not in v.reached}

    def _take_replan(self, plan: Plan, uploads: Mapping[str, str], dropped: set[str], why: str) -> None:
        """The re-planned plan as flown: a vehicle now on its new route takes it (its tasks, arrivals, mission
        items); one whose switch failed keeps the plan it flies."""
        mine = {u.uav: u for u in plan.uavs}
        for uav, status in uploads.items():
            if status != self.SWITCHED:
                mine[uav] = self.plans[uav]
                continue
            up = mine[uav]
            v = self.vehicles[uav]
            served = {t for o in self.vehicles.values() for t in o.reached}
            v.tasks = [*(t for t in v.tasks if t in v.reached), *(t for t in up.tasks if t not in served)]
            if up.trajectory is not None:
                v.planned_end = float(up.trajectory.t[-1])
                self.arrivals[uav] = planned_arrivals(up.trajectory, self.mission, up.tasks)
        self.plan = plan.model_copy(update={"uavs": [mine[u.uav] for u in plan.uavs]})
        self.plans = {u.uav: u for u in self.plan.uavs}
        for uav in uploads:
            if uploads[uav] == self.SWITCHED:
                self.task_seq[uav] = self._task_items(uav, self.vehicles[uav].autopilot, self.speeds)
        for uav in dropped:
            note = f"its unserved tasks were re-planned ({why})"
            if note not in self.vehicles[uav].notes:
                self.vehicles[uav].notes.append(note)

    def _unplaced(self, left: set[str], result: Replan, uploads: Mapping[str, str]) -> dict[str, str]:
        """Of the tasks unserved before the re-plan that no vehicle still flying now has on the route it flies
        (``left``), those not reached meanwhile, each with why: the planner's reason, or the failed switch of
        the vehicle it was given to."""
        reached = {t for v in self.vehicles.values() for t in v.reached}
        given = {t: up.uav for up in result.plan.uavs for t in up.tasks}
        planner = {u.task: u.reason for u in result.unplaceable}
        out: dict[str, str] = {}
        for t in sorted(left - reached):
            if t in planner:
                out[t] = planner[t]
            elif t in given and uploads.get(given[t], self.SWITCHED) != self.SWITCHED:
                out[t] = f"re-planned onto {given[t]}, whose new route was not switched to: {uploads[given[t]]}"
            else:
                out[t] = "no vehicle still flying has it on the route it flies after the re-plan"
        return out

    def _switch(self, uav: str, up: UavPlan) -> str:
        """Upload a vehicle's new mission in flight, verify it, and set its current item to the new route's first
        waypoint (past the take-off item): the vehicle turns onto the new route without landing."""
        from gcs.mavlink.upload import PymavlinkBackend, UploadOptions, VehicleLink, VehiclePlans, upload_vehicle

        v = self.vehicles[uav]
        link = self._link(uav)
        if link is None or up.trajectory is None:
            return "no link" if link is None else "no trajectory"
        try:
            built = build_mission(up, self.mission, v.autopilot, BuildOptions(speeds=self.speeds))  # type: ignore[arg-type]
        except MissionBuildError as exc:
            return f"refused: {exc}"
        spec = link.entry.spec
        vl = VehicleLink(spec.url, v.autopilot, system_id=spec.system_id)
        backend = PymavlinkBackend(vl, threading.Event(), transport=link.tap())
        res = upload_vehicle(VehiclePlans(built, [], [], []), backend,
                             UploadOptions(fence=False, rally=False, ceiling=False, home_limit=None,
                                           home_alt_limit=None, connect_timeout=5.0))
        if not res.ok:
            return f"{res.state.value}: {res.error}"
        first = next((i.seq for i in built.items if i.command == 16 and i.seq > 1), None)
        if first is None:
            return "verified, but the new mission has no waypoint to switch to"
        client = MissionClient(link.tap(), spec.system_id, 1, LinkTiming())
        try:
            if v.autopilot == "px4":
                fly._set_current_px4(client, first)
            else:
                client.set_current(first)
        except MissionProtocolError as exc:
            return f"verified, but the current item was not set: {exc}"
        finally:
            client.transport.close()
        with self.lock:
            self._seq_guard[uav] = first
        return "verified"


def new_vehicle_flights(plan: Plan, chosen: Mapping[str, tuple[str, Autopilot]]) -> dict[str, JsonObject]:
    """The persisted start of each vehicle's part: departure and planned end on the mission clock, its tasks."""
    out: dict[str, JsonObject] = {}
    for up in plan.uavs:
        if up.uav not in chosen:
            continue
        vehicle, ap = chosen[up.uav]
        t = up.trajectory.t if up.trajectory is not None else [up.departure_delay, up.departure_delay]
        out[up.uav] = VehicleFlight(up.uav, vehicle, ap, departure=float(t[0]), planned_end=float(t[-1]),
                                    tasks=list(up.tasks), eta=float(t[-1])).as_dict()
    return out


class FlightRunner:
    """This replica's flights: start, abort, lease renewal, and take-over of orphaned flights on start."""

    def __init__(self, fstore: FlightStore, hub: VehicleHub, settings: FlightSettings, owner: str,
                 lease_seconds: float = 30.0, heartbeat_seconds: float = 5.0) -> None:
        self.fstore, self.hub, self.settings, self.owner = fstore, hub, settings, owner
        self.lease_seconds, self.heartbeat_seconds = lease_seconds, heartbeat_seconds
        self.flights: dict[str, MissionFlight] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, name="flight-leases", daemon=True)

    def start(self) -> int:
        """Renew leases from now on; take over orphaned active flights; returns how many were resumed."""
        self._beat.start()
        return self.resume_orphans()

    def resume_orphans(self) -> int:
        n = 0
        for rec in self.fstore.claim_orphans(self.owner, self.lease_seconds):
            if rec.plan is None or rec.t0 is None:
                self.fstore.update(rec.id, owner=self.owner, state="failed", finished_at=time.time(),
                                   reason="the service stopped before the flight's clock started; nothing was "
                                          "started on the vehicles by this flight after that")
                continue
            from gcs.store import Store  # noqa: F401  (the mission body comes from the main store)

            body = self.fstore.store.get_mission(rec.mission_id)
            if body is None:
                continue
            plan = Plan.model_validate_json(rec.plan)
            mission = Mission.model_validate_json(body.body)
            self.launch(rec, plan, mission, resumed=True)
            n += 1
        return n

    def launch(self, rec: FlightRecord, plan: Plan, mission: Mission, resumed: bool = False) -> MissionFlight:
        from gcs.flights.trajectory import TrajectoryModeFlight

        kind = TrajectoryModeFlight if rec.mode == "trajectory" else MissionFlight
        flight = kind(rec, plan, mission, self.hub, self.fstore, self.settings, self.owner, resumed,
                      on_end=self._ended)
        with self._lock:
            self.flights[rec.id] = flight
        return flight.start()

    def _ended(self, flight_id: str) -> None:
        with self._lock:
            self.flights.pop(flight_id, None)

    def get(self, flight_id: str) -> MissionFlight | None:
        with self._lock:
            return self.flights.get(flight_id)

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.heartbeat_seconds):
            with self._lock:
                ids = list(self.flights)
            lost = lost_leases(lambda held: self.fstore.renew(self.owner, held, self.lease_seconds), ids, log,
                               "flight lease renewal failed")
            for fid in lost:
                f = self.get(fid)
                if f is not None:
                    f.stop.set()

    def stop(self) -> None:
        """Stop monitoring (the flights stay active in the store for a restart or another replica)."""
        self._stop.set()
        with self._lock:
            flights = list(self.flights.values())
        for f in flights:
            f.stop.set()
        for f in flights:
            f.join(2.0)
