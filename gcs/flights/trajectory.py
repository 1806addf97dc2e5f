"""Flights in trajectory mode: the plan's trajectories streamed as setpoints (``gcs.mavlink.fly.TrajectoryFlight``).

The same flight as ``MissionFlight`` (state machine, store, monitoring, abort, re-planning) with the vehicles
flown by the GCS's setpoint stream on one shared clock instead of their uploaded missions: the stream's phases
and its samples (the vehicle's own GLOBAL_POSITION_INT on its own clock) feed the flight's live state, track
and report; abort goes through ``TrajectoryFlight.abort``; a re-plan is spliced into the streams. Every link
is a tap of the hub's shared link. A restarted service cannot continue a stream it did not start: a resumed
trajectory flight only monitors, and says the vehicles are on their own offboard-loss failsafe.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.flights.runner import AbortAction, MissionFlight, VehicleFlight
from gcs.mavlink.fly import FlightSample, Phase, TrajectoryFlight, TrajectoryOptions
from gcs.mavlink.items import Autopilot
from gcs.mavlink.transport import Transport
from gcs.mavlink.upload import VehicleLink
from gcs.vehicles.hub import SharedLink
from planner.model import UavPlan

if TYPE_CHECKING:
    from planner.replan import VehicleState as PlanState

# the stream's phases as the flight's vehicle phases (ABORTED: see _phase)
PHASES: dict[Phase, str] = {
    Phase.PENDING: "waiting", Phase.CONNECTING: "waiting", Phase.WAITING: "waiting", Phase.ARMING: "started",
    Phase.TAKING_OFF: "started", Phase.TRACKING: "airborne", Phase.LANDING: "airborne", Phase.LANDED: "landed",
    Phase.LOST: "lost", Phase.FAILED: "failed",
}
STREAMING = frozenset({Phase.TAKING_OFF, Phase.TRACKING, Phase.LANDING})


class TrajectoryModeFlight(MissionFlight):
    """One flight in trajectory mode (see the module)."""

    SWITCHED = "spliced"

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # Any: MissionFlight's parameters, passed on
        super().__init__(*args, **kwargs)
        self.tflight: TrajectoryFlight | None = None
        self._reports: queue.SimpleQueue[FlightSample | tuple[str, Phase]] = queue.SimpleQueue()
        self._streaming: set[str] = set()  # vehicles whose positions come from the stream's samples
        self._stream_phase: dict[str, Phase] = {}

    def _task_items(self, uav: str, autopilot: Autopilot, speeds: str) -> dict[str, int]:
        return {}  # no mission is flown: the vehicle's mission progress says nothing about this flight

    # -- the start: one TrajectoryFlight over the hub's links --
    def _start_all(self) -> None:
        links: dict[str, VehicleLink] = {}
        shared: dict[int, SharedLink] = {}
        for uav, v in self.vehicles.items():
            link = self._link(uav)
            if link is None:
                v.phase, v.error = "failed", "no link"
                continue
            spec = link.entry.spec
            links[uav] = VehicleLink(spec.url, v.autopilot, system_id=spec.system_id)
            shared[spec.system_id] = link
        if not links:
            return

        def tap(vl: VehicleLink) -> Transport:
            return shared[vl.system_id].tap()

        options = TrajectoryOptions(time_scale=self.time_scale, start_timeout=self.settings.start_timeout,
                                    link_timeout=max(3.0, self.settings.lost_after * self.time_scale))
        plan = self.plan.model_copy(update={"uavs": [u for u in self.plan.uavs if u.uav in links]})
        self.tflight = TrajectoryFlight(plan, self.mission, links, options, transport=tap,
                                        on_sample=self._reports.put, on_phase=lambda u, ph: self._reports.put((u, ph)))
        self.state = "flying"
        self._persist()
        threading.Thread(target=self._fly, name=f"trajectory-{self.id[:8]}", daemon=True).start()

    def _monitor(self) -> None:
        super()._monitor()
        if self.stop.is_set() and self.tflight is not None and self.state in ("starting", "flying", "aborting"):
            # the service stops (or lost the flight's lease): the streams end with it; the vehicles are told
            # to hold where they are rather than left to find the stream gone
            self._event(None, "stream_stopped", "the service stops monitoring: every vehicle still streaming "
                        "switched to hold (a restarted service monitors, it does not stream again)")
            self.tflight.abort(None, "hold")

    def _fly(self) -> None:
        assert self.tflight is not None
        try:
            result = self.tflight.run()
        except Exception as exc:  # reported on every vehicle still in the air, never silently
            self._event(None, "stream_failed", f"the setpoint streams stopped: {exc!r}")
            return
        with self.lock:
            for uav, r in result.vehicles.items():
                v = self.vehicles[uav]
                v.notes += [n for n in r.notes if n]
                v.notes += [f"watchdog: {w}" for w in r.watchdog]
                if r.error and v.error is None and r.phase is not Phase.ABORTED:
                    v.error = r.error

    def _clock_started(self) -> None:
        """Mission time 0 is the stream's trajectory time 0 (the moment the last vehicle met the start gate)."""
        start = self.tflight.gate.start if self.tflight is not None else None
        if self.t0 is None and start is not None:
            self.t0 = time.time() - (time.monotonic() - start)
            self._persist(t0=self.t0)

    # -- what the streams report --
    def _take_reports(self, now: float) -> None:
        while True:
            try:
                got = self._reports.get_nowait()
            except queue.Empty:
                return
            if isinstance(got, FlightSample):
                self._sample(got)
            else:
                self._phase(*got)

    def _phase(self, uav: str, phase: Phase) -> None:
        v = self.vehicles[uav]
        self._stream_phase[uav] = phase
        self._clock_started()
        if phase in STREAMING:
            self._streaming.add(uav)
        else:
            self._streaming.discard(uav)
        if phase is Phase.ARMING:
            v.started_at = round(self.mission_time(), 2)
            self._event(uav, "started", f"arming at mission time {v.started_at:.1f} s (planned departure "
                        f"{v.departure:.1f} s)")
        if phase is Phase.ABORTED:  # in the air: flying the abort's mode home or down; on the ground: stays
            v.phase = "aborting" if v.phase in ("started", "airborne", "aborting") else "not_started"
            if v.phase == "not_started":
                v.notes.append("not started: aborted before its departure")
        elif phase is Phase.LOST:
            if v.phase != "lost":
                v.notes.append(f"link lost at mission time {self.mission_time():.1f} s: left to the vehicle's "
                               "own failsafe")
                v.phase = "lost"
                self._lost_reported.add(uav)
                self._drop({uav}, "link lost")
        elif phase is Phase.FAILED:
            v.phase = "failed"
            r = self.tflight.result.vehicles[uav] if self.tflight is not None else None
            v.error = r.error if r is not None else "failed"
            self._event(uav, "start_failed", v.error or "failed")
        elif PHASES[phase] != v.phase and v.phase not in ("lost", "aborting"):
            v.phase = PHASES[phase]
            if phase is Phase.TRACKING:
                v.airborne_seen = True
            if phase is Phase.LANDED:
                self._event(uav, "landed", f"touched down and disarmed at mission time {self.mission_time():.1f} s")
        self._event(uav, "phase", f"trajectory stream: {phase.value}")

    def _sample(self, s: FlightSample) -> None:
        """One of the vehicle's own positions, on its own clock (trajectory time = mission time)."""
        v = self.vehicles[s.uav]
        p = np.asarray(s.position, dtype=np.float64)
        v.position = [round(float(c), 2) for c in p]
        g = self.frame.to_geodetic(p)
        link = self._link(s.uav)
        snap = link.snapshot() if link is not None else None
        self._track(s.uav, s.tau, float(g[0]), float(g[1]), float(g[2]), p, snap.mode if snap else None,
                    snap.armed if snap else None)
        self._tasks(s.uav, v, p, s.tau)

    def _position(self, uav: str, v: VehicleFlight,
                  msg: Any, now: float) -> None:  # Any: a pymavlink GLOBAL_POSITION_INT (pymavlink is untyped)
        if uav not in self._streaming:  # after the stream (an abort's RTL, a failsafe): the link's positions
            super()._position(uav, v, msg, now)

    # -- operator actions --
    def _command_abort(self, uav: str, link: SharedLink, action: AbortAction) -> str:
        phase = self._stream_phase.get(uav)
        if self.tflight is not None and phase is not None and phase not in (Phase.LANDED, Phase.ABORTED,
                                                                            Phase.LOST, Phase.FAILED):
            self.tflight.abort({uav}, action)
            self.vehicles[uav].phase = "aborting"
            return f"{action} accepted (setpoint stream stopped)"
        return super()._command_abort(uav, link, action)

    def abort(self, uavs: set[str] | None, action: AbortAction, replan: bool = False) -> dict[str, str]:
        if self.tflight is not None:  # a vehicle still on the ground waiting for its departure: its stream ends
            waiting = [u for u in (uavs if uavs is not None else self.vehicles)
                       if self.vehicles[u].phase in ("waiting", "not_started")]
            if waiting:
                self.tflight.abort(set(waiting), action)
        return super().abort(uavs, action, replan)

    # -- re-planning: spliced into the streams --
    def _states_for_replan(self, dropped: set[str]) -> tuple[float, dict[str, PlanState]]:
        """The vehicles still streaming fly their plan's clock: their states are where the plan puts them
        ``replan_lead`` wall seconds from now, the moment the new trajectories take over."""
        from planner.replan import state_from_plan

        tau = self.mission_time()
        at = tau + self.settings.replan_lead * self.time_scale
        states = self._states(dropped, tau)
        with self.lock:
            for uav in list(states):
                up = self.plans.get(uav)
                if uav in dropped or up is None or up.trajectory is None or uav not in self._streaming:
                    continue
                st = state_from_plan(self.mission, up, at)
                served = st.served | frozenset(self.vehicles[uav].reached)
                states[uav] = replace(st, served=served, remaining=tuple(t for t in st.remaining if t not in served),
                                      endurance_left=min(st.endurance_left, states[uav].endurance_left))
        return at, states

    def _hold_fleet(self, dropped: set[str]) -> list[str]:
        """The streams fly the plan's clock: nobody holds, the clock runs on (the splice takes over later)."""
        return []

    def _timing_tolerance(self) -> float:
        return 0.0  # the setpoint streams fly the plan's clock

    def _switch(self, uav: str, up: UavPlan) -> str:
        if self.tflight is None or up.trajectory is None:
            return "no setpoint stream" if self.tflight is None else "no trajectory"
        try:
            self.tflight.splice(uav, up.trajectory, float(up.trajectory.t[0]))
        except ValueError as exc:
            return f"not spliced: {exc}"
        return self.SWITCHED

