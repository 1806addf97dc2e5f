"""Flight operations through the service's flight runner: start spread and drop-out to re-plan verified.

A planned mission (``paper-60-6`` by default) is flown by mock vehicles (``sitl_mocks``, one per UAV, in
child processes, over loopback UDP) through the same parts the service uses: ``VehicleHub`` (one shared
link per vehicle), the pre-flight checks, ``FlightRunner`` with its store, in mission mode (the missions
uploaded and verified first) or trajectory mode. Measured from the vehicles' own telemetry:

1. **Start spread**: each vehicle's departure error (its first airborne sample against its trajectory's
   first time, the flight report's ``departure_error``); the spread is the largest minus the smallest.
2. **Drop-out to re-plan verified**: at ``--at`` of the makespan the vehicle with the most unserved tasks
   is aborted (RTL) and its tasks re-planned by the runner (``MissionFlight.replan_now``): seconds from
   the event to the re-plan made (``planned_s``) and to every changed vehicle switched (mission mode: the
   new mission uploaded, read back and its current item set, ``verified_s``; trajectory mode: spliced).
   Target (issue 14): <= 10 s for 60 tasks and 6 UAVs. A lost link adds ``flights.lost_after`` (LOST_AFTER here)
   of detection before this event.
3. What the flight then did: tasks reached against planned, state, closest approach between vehicles.

    .venv/bin/python -m bench.flights [--mode mission|trajectory] [--preset paper-60-6] [--seed 1]
                                      [--at 0.4] [--speedup 10]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import publish
from gcs.flights.checks import check_vehicle
from gcs.flights.runner import FlightRunner, MissionFlight, new_vehicle_flights
from gcs.flights.settings import FlightSettings
from gcs.flights.store import FlightRecord, FlightStore
from gcs.mavlink.builder import BuildOptions
from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.upload import UploadOptions, VehicleLink, upload_fleet
from gcs.pathdb import open_path_store
from gcs.replica import new_owner_id
from gcs.settings import ConfiguredVehicle
from gcs.store import Store
from gcs.vehicles.hub import VehicleHub
from planner.context import PlanContext
from planner.model import Mission, Plan
from planner.pipeline import plan_mission
from planner.scenarios import generate
from sitl_mocks.process_fleet import ProcessMockFleet, VehicleSpec
from tests.support.links import vehicle_links
from tests.support.plans import home_of

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench"
TARGET_S = 10.0
LOST_AFTER = 15.0


def _wait(pred: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _fly(flight: MissionFlight, at_s: float, timeout: float) -> dict[str, Any]:
    """Wait for mission time ``at_s``, drop the busiest vehicle, re-plan; then fly to the end."""
    _wait(lambda: flight.t0 is not None and flight.mission_time() >= at_s, timeout, "the drop-out time")
    with flight.lock:
        left = {u: [t for t in v.tasks if t not in v.reached] for u, v in flight.vehicles.items()
                if v.phase == "airborne"}
    dropped = max(left, key=lambda u: (len(left[u]), u))
    event_at = flight.mission_time()
    flight.abort({dropped}, "rtl")
    record = flight.replan_now({dropped}, "bench: aborted")
    with flight.lock:  # where and when each switched vehicle's new flight leaves its start, as re-planned
        takeover = {u: (up.departure_delay, list(up.trajectory.position[0])) for u, up in flight.plans.items()
                    if record.get("uploads", {}).get(u) == flight.SWITCHED and up.trajectory is not None}
    _wait(lambda: not flight._thread.is_alive(), timeout, "the flight's end")
    return {"dropped": dropped, "unserved_of_dropped": len(left[dropped]), "event_mission_time_s": event_at,
            "replan": record, "replans": list(flight.replans), "takeover": takeover}


def _closest_after(fstore: FlightStore, flight_id: str, at: float, mission: Any, dropped: str) -> dict[str, Any]:
    """Closest approach of two airborne vehicles from mission time ``at`` on (their own telemetry, as the
    report's), among the vehicles still flying and with the dropped one (on its RTL, not deconflicted)."""
    from gcs.flights.report import _track, closest_between

    ground = float(mission.depot.position[2])
    by_uav: dict[str, list[Any]] = {}
    for _, smp in fstore.samples(flight_id):
        if smp.t >= at:
            by_uav.setdefault(smp.uav, []).append(smp)
    tracks = {u: _track(sorted(v, key=lambda x: x.t), 1.0, ground) for u, v in by_uav.items()}

    def fmt(got: tuple[float | None, Any, float | None]) -> dict[str, Any] | None:
        d, pair, t = got
        return None if d is None else {"distance": round(d, 3), "uavs": list(pair), "t": t}

    return {"closest_after_replan": fmt(closest_between({u: tr for u, tr in tracks.items() if u != dropped})),
            "closest_after_replan_with_dropped": fmt(closest_between(tracks))}


def _takeover_errors(fstore: FlightStore, flight_id: str, takeover: dict[str, tuple[float, list[float]]]
                     ) -> dict[str, float | None]:
    """Per switched vehicle, metres from its first telemetry sample at or after its new departure (mission time)
    to where the re-plan starts its new flight: the re-plan's deconfliction holds only if this is small."""
    first: dict[str, tuple[float, float]] = {}
    for _, smp in fstore.samples(flight_id):
        if smp.uav in takeover:
            at, p = takeover[smp.uav]
            if smp.t >= at - 0.25 and (smp.uav not in first or smp.t < first[smp.uav][0]):
                first[smp.uav] = (smp.t, math.dist((smp.x, smp.y, smp.z), p))
    return {u: (round(first[u][1], 2) if u in first else None) for u in takeover}


def run(preset: str, seed: int, at: float, mode: str, speedup: float, worker: bool = True) -> dict[str, Any]:
    mission = generate(preset, seed)
    work = Path(tempfile.mkdtemp(prefix="bench-flights-"))
    paths = open_path_store(work / "pathdb")
    w0 = time.perf_counter()
    plan = plan_mission(mission, context=PlanContext(store=paths))
    cold_s = time.perf_counter() - w0
    uavs = [u.uav for u in plan.uavs if u.tasks]
    specs = [VehicleSpec(system_id=i + 1, home=home_of(mission), speedup=speedup) for i in range(len(uavs))]
    # paper-60-6 routes take up to 88 % of endurance (the 20 % default reserve refuses them); links lost only after
    # LOST_AFTER s: at 3 s the six mock processes' HEARTBEATs, starved on a loaded 2-core machine, flapped and every
    # flap dropped a vehicle (measured: 30 losses in one run, each a re-plan)
    settings = FlightSettings(replan=True, battery_reserve=10.0, lost_after=LOST_AFTER, replan_worker=worker)
    with ProcessMockFleet(specs) as fleet:
        # the set-up upload (not measured) with the patience of a loaded machine's mock processes
        links = vehicle_links(fleet, uavs, timing=LinkTiming(timeout=3.0, item_timeout=1.0, retries=10))
        if mode == "mission":
            _upload(plan, mission, links)
        store = Store(f"sqlite:///{work / 'gcs.sqlite3'}")
        store.migrate()
        mission_id = store.add_mission(mission.model_dump(mode="json", by_alias=True), mission.name)[0].id
        fstore = FlightStore(store)
        hub = VehicleHub({u: ConfiguredVehicle(url=lk.url, system_id=lk.system_id) for u, lk in links.items()},
                         lost_after=settings.lost_after)
        hub.start()
        runner = FlightRunner(fstore, hub, settings, new_owner_id())
        try:
            _preflight(plan, mission, uavs, hub, settings, mode)
            vehicles = new_vehicle_flights(plan, {u: (u, "px4") for u in uavs})
            rec = fstore.add(mission_id, mode, {"speeds": "mean", "path_db_dir": str(work / "pathdb")}, vehicles,
                             plan.model_dump_json(), speedup, runner.owner, 3600.0)
            flight = runner.launch(rec, plan, mission)
            timeout = 3 * plan.objective.makespan / speedup + 120
            flown = _fly(flight, at * plan.objective.makespan, timeout)
            final = fstore.get(rec.id)
            assert final is not None
        finally:
            runner.stop()
            hub.stop()
    return {
        "preset": preset, "seed": seed, "mode": mode, "speedup": speedup, "at": at, "replan_worker": worker,
        "uavs": len(uavs), "tasks": len(mission.tasks), "cold_pipeline_s": cold_s,
        **_outcome(plan, mission, fstore, rec.id, final, flown),
    }


def _upload(plan: Plan, mission: Mission, links: dict[str, VehicleLink]) -> None:
    """The mission-mode upload to every vehicle; raise naming the ones that failed."""
    ups = upload_fleet(plan, mission, links, UploadOptions(connect_timeout=20.0))
    bad = {u: r.error for u, r in ups.items() if not r.ok}
    if bad:
        raise RuntimeError(f"upload failed: {bad}")


def _preflight(plan: Plan, mission: Mission, uavs: list[str], hub: VehicleHub, settings: FlightSettings,
               mode: str) -> None:
    """Wait for every vehicle's home, then the runner's own pre-flight checks; raise on a refusal."""
    _wait(lambda: all((lk := hub.link(u)) is not None and lk.connected and lk.snapshot().home
                      for u in uavs), 60, "the vehicles' homes")
    plans = {u.uav: u for u in plan.uavs}
    checks = {u: check_vehicle(plans[u], mission, u, hub.link(u), settings, "px4",  # type: ignore[arg-type]
                               BuildOptions(), mode) for u in uavs}
    refused = {u: c.refusals for u, c in checks.items() if c.refusals}
    if refused:
        raise RuntimeError(f"pre-flight refused: {refused}")


def _outcome(plan: Plan, mission: Mission, fstore: FlightStore, flight_id: str, final: FlightRecord,
             flown: dict[str, Any]) -> dict[str, Any]:
    """The flight's figures from the runner's report, its telemetry and the re-plans it ran."""
    report = final.report or {}
    after = _closest_after(fstore, flight_id, flown["event_mission_time_s"], mission, flown["dropped"])
    takeover = _takeover_errors(fstore, flight_id, flown["takeover"])
    departures = {u: e.get("departure_error") for u, e in report.get("vehicles", {}).items()}
    known = [d for d in departures.values() if d is not None]
    reached = {u: len(v["reached"]) for u, v in final.vehicles.items()}
    rp = flown["replan"]
    return {
        "plan_makespan_s": plan.objective.makespan, "load": os.getloadavg(),
        "departure_error_s": departures,
        "start_spread_s": (max(known) - min(known)) if known else None,
        "dropped": flown["dropped"], "unserved_of_dropped": flown["unserved_of_dropped"],
        "event_mission_time_s": flown["event_mission_time_s"],
        "planned_s": rp.get("planned_s"), "verified_s": rp.get("verified_s"), "uploads": rp.get("uploads"),
        "reassigned": rp.get("reassigned"), "unplaceable": rp.get("unplaceable"), "replan_error": rp.get("error"),
        "replan_cpu_s": rp.get("cpu_s"), "orphaned": rp.get("orphaned"), "replan_timings": rp.get("timings"),
        "replans": [{k: r.get(k) for k in ("at", "why", "newly_dropped", "orphaned", "reassigned", "unplaceable",
                                           "uploads", "planned_s", "verified_s", "cpu_s")} for r in flown["replans"]],
        "state": final.state, "reason": final.reason, "tasks_reached": reached,
        "tasks_planned": sum(len(u.tasks) for u in plan.uavs),
        "unreached": report.get("unreached"), "closest_approach": report.get("closest_approach"),
        "min_separation": plan.min_separation, **after, "takeover_error_m": takeover,
    }


def report_text(res: dict[str, Any], command: str) -> str:
    v = res["verified_s"]
    met = "met" if v is not None and v <= TARGET_S and res["replan_error"] is None else "NOT met"
    deps = res["departure_error_s"]
    return "\n".join([
        "# Flight operations through the flight runner (mock fleet)",
        "",
        f"- command: `{command}`",
        f"- {res['preset']} seed {res['seed']}: {res['tasks']} tasks, {res['uavs']} UAVs, makespan "
        f"{res['plan_makespan_s']:.1f} s; {res['mode']} mode at {res['speedup']:g}x; load average "
        f"{res['load'][0]:.1f} (machine shared)",
        f"- start spread (departure error, largest - smallest, from the vehicles' telemetry): "
        f"{res['start_spread_s']:.2f} s" if res["start_spread_s"] is not None else "- start spread: no samples",
        f"  (per vehicle: {', '.join(f'{u} {d:+.2f} s' for u, d in deps.items() if d is not None)}; "
        f"median |error| {statistics.median([abs(d) for d in deps.values() if d is not None] or [0.0]):.2f} s, "
        f"mission seconds; telemetry sampled at 2 Hz of mission time)",
        f"- drop-out: {res['dropped']} aborted at mission time {res['event_mission_time_s']:.1f} s with "
        f"{res['unserved_of_dropped']} unserved tasks; re-plan made in {res['planned_s']} s, every changed vehicle "
        f"switched in **{v} s** (target <= {TARGET_S:g} s: {met}); uploads {res['uploads']}",
        f"- its orphaned tasks {res['orphaned']}; reassigned {res['reassigned']}; unplaceable {res['unplaceable']}; "
        f"CPU of the re-plan thread {res['replan_cpu_s']} s (wall figures are the shared machine's)"
        + f"; every re-plan of the flight: {res['replans']}"
        + (f"; error: {res['replan_error']}" if res["replan_error"] else ""),
        f"- the flight: {res['state']} ({res['reason'] or 'no reason given'}); tasks reached "
        f"{sum(res['tasks_reached'].values())} of {res['tasks_planned']} planned; closest approach "
        f"{res['closest_approach']}; after the re-plan (t >= {res['event_mission_time_s']:.1f} s) between the "
        f"vehicles still flying {res['closest_after_replan']}, with the dropped one on its RTL "
        f"{res['closest_after_replan_with_dropped']} (the plan's separation {res['min_separation']}); each "
        f"switched vehicle's distance at its new departure from its re-planned start {res['takeover_error_m']}",
        "",
    ])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--mode", choices=("mission", "trajectory"), default="mission")
    ap.add_argument("--preset", default="paper-60-6")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--at", type=float, default=0.4, help="drop-out time as a share of the plan's makespan")
    ap.add_argument("--speedup", type=float, default=10.0, help="mock vehicles' (and the flight's) time scale")
    ap.add_argument("--in-process", action="store_true", help="re-plan in the service's process (the old way)")
    args = ap.parse_args(argv)
    command = (f"python -m bench.flights --mode {args.mode} --preset {args.preset} --seed {args.seed} "
               f"--at {args.at:g} --speedup {args.speedup:g}" + (" --in-process" if args.in_process else ""))
    res = run(args.preset, args.seed, args.at, args.mode, args.speedup, worker=not args.in_process)
    publish(OUT, f"flights_{args.mode}" + ("_in_process" if args.in_process else ""), report_text(res, command),
            command, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
