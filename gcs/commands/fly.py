"""``gcs fly PLAN.json --mission MISSION.json --vehicle uav1=URL[,sysid=N][,autopilot=..] ... --mode MODE``.

The service's flight runner without the service: the same pre-flight checks (each refusal named), the
synchronised start on one clock (mission mode: each uploaded mission started at its departure; trajectory
mode: the trajectories streamed as setpoints), monitoring until every vehicle is down, then the
flown-vs-planned report.
Ctrl-C aborts every vehicle (RTL). The flight and its tracks are kept in ``--db`` (SQLite; default a
temporary file) and the tracks written with ``--tracks FILE.csv|FILE.geojson``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.commands import Subcommands
from gcs.commands.export import with_plan_and_mission
from gcs.commands.validate import EXIT_INVALID

if TYPE_CHECKING:
    from gcs.flights.runner import MissionFlight
    from gcs.flights.settings import FlightSettings
    from gcs.flights.store import FlightStore
    from gcs.mavlink.items import Autopilot
    from gcs.settings import ConfiguredVehicle
    from gcs.vehicles.hub import VehicleHub
    from planner.model import Mission, Plan

EXIT_REFUSED = 3
EXIT_NOT_DONE = 1


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("fly", help="pre-flight checks, start on one clock, monitor")
    p.add_argument("plan", type=Path, help="plan JSON file")
    p.add_argument("--mission", type=Path, required=True, help="the mission JSON the plan was made for")
    p.add_argument("--vehicle", action="append", default=[], required=True,
                   metavar="UAV=URL[,sysid=N][,autopilot=px4|ardupilot]", help="the vehicle flying one planned UAV")
    p.add_argument("--mode", choices=("mission", "trajectory"), default="mission",
                   help="mission: each uploaded mission started at its planned departure; trajectory: the "
                        "trajectories streamed as setpoints on one clock (no upload needed)")
    p.add_argument("--time-scale", type=float, default=1.0, help="mission seconds per wall second (SITL speed-up)")
    p.add_argument("--speeds", choices=("mean", "model"), default="mean", help="the build option of the upload")
    p.add_argument("--db", type=Path, default=None, help="SQLite file keeping the flight (default: temporary)")
    p.add_argument("--tracks", type=Path, default=None, help="write the flown tracks (.csv or .geojson)")
    p.add_argument("-o", "--report", type=Path, default=None, help="write the flown-vs-planned report (JSON)")
    p.set_defaults(func=run)


@with_plan_and_mission
def run(args: argparse.Namespace, plan: Plan, mission: Mission) -> int:
    from gcs.commands.vehicles import parse_named
    from gcs.flights.runner import FlightRunner, new_vehicle_flights
    from gcs.flights.settings import FlightSettings
    from gcs.flights.store import FlightStore
    from gcs.replica import new_owner_id
    from gcs.store import Store
    from gcs.vehicles.hub import VehicleHub

    try:
        named = dict(parse_named(s) for s in args.vehicle)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    unknown = sorted(set(named) - {u.uav for u in plan.uavs})
    if unknown:
        print(f"error: --vehicle {', '.join(unknown)}: not in the plan", file=sys.stderr)
        return EXIT_INVALID
    settings = FlightSettings()
    db = args.db or Path(tempfile.mkdtemp(prefix="gcs-fly-")) / "flight.sqlite3"
    store = Store(f"sqlite:///{db}")
    store.migrate()
    # the mission must be in the store (flights belong to a mission)
    mission_id = store.add_mission(mission.model_dump(mode="json", by_alias=True), mission.name)[0].id
    fstore = FlightStore(store)
    hub = VehicleHub(named, lost_after=settings.lost_after)
    hub.start()
    runner = FlightRunner(fstore, hub, settings, new_owner_id())
    try:
        autopilots = _preflight(args, plan, mission, named, hub, settings)
        if autopilots is None:
            return EXIT_REFUSED
        vehicles = new_vehicle_flights(plan, {u: (u, ap) for u, ap in autopilots.items()})
        rec = fstore.add(mission_id, args.mode, {"speeds": args.speeds}, vehicles, plan.model_dump_json(),
                         args.time_scale, runner.owner, 3600.0)
        flight = runner.launch(rec, plan, mission)
        print(f"flight {rec.id}: started ({args.mode} mode, time scale {args.time_scale:g})", file=sys.stderr)
        _monitor(flight)
        return _outcome(args, fstore, rec.id)
    finally:
        runner.stop()
        hub.stop()
        store.close()


def _preflight(args: argparse.Namespace, plan: Plan, mission: Mission, named: dict[str, ConfiguredVehicle],
               hub: VehicleHub, settings: FlightSettings) -> dict[str, Autopilot] | None:
    """Each vehicle's autopilot once its link is up (or the start timeout passed) and every pre-flight
    check passed; None, each refusal printed, when one did not."""
    from gcs.flights.checks import check_vehicle
    from gcs.mavlink.builder import BuildOptions

    uavs = {u.uav: u for u in plan.uavs}
    deadline = time.monotonic() + settings.start_timeout
    while time.monotonic() < deadline and not all(
            (lk := hub.link(n)) is not None and lk.connected and lk.snapshot().home for n in named):
        time.sleep(0.2)
    results = {u: check_vehicle(uavs[u], mission, u, hub.link(u), settings,  # type: ignore[arg-type]
                                named[u].autopilot, BuildOptions(speeds=args.speeds), args.mode)
               for u in named}
    refused = False
    for u, r in results.items():
        for f in r.refusals:
            refused = True
            print(f"{u}: REFUSED {f['check']}: {f['message']}", file=sys.stderr)
    return None if refused else {u: r.autopilot or "px4" for u, r in results.items()}


def _monitor(flight: MissionFlight) -> None:
    """Print each vehicle's progress every second until the flight ends; Ctrl-C aborts every vehicle (RTL)."""
    try:
        while flight._thread.is_alive():
            flight.join(1.0)
            with flight.lock:
                line = "  ".join(f"{u}: {v.phase} {len(v.reached)}/{len(v.tasks)} tasks"
                                 + (f" {v.delay:+.1f} s" if v.delay is not None else "")
                                 for u, v in flight.vehicles.items())
            print(f"t={flight.mission_time():7.1f} s  {line}", file=sys.stderr)
    except KeyboardInterrupt:
        print("interrupted: aborting every vehicle (RTL)", file=sys.stderr)
        for u, msg in flight.abort(None, "rtl").items():
            print(f"{u}: {msg}", file=sys.stderr)
        flight.join()


def _outcome(args: argparse.Namespace, fstore: FlightStore, flight_id: str) -> int:
    """The ended flight's tracks and report written (as asked) and printed; the exit code."""
    from gcs.flights.report import tracks_csv, tracks_geojson

    final = fstore.get(flight_id)
    assert final is not None
    samples = [s for _, s in fstore.samples(flight_id)]
    if args.tracks:
        text = tracks_csv(samples) if args.tracks.suffix == ".csv" else tracks_geojson(samples, flight_id)
        args.tracks.write_text(text)
    report = final.report or {}
    if args.report:
        args.report.write_text(json.dumps(report, indent=2))
    print(json.dumps({"flight": flight_id, "state": final.state, "reason": final.reason,
                      "vehicles": final.vehicles, "report": report}, indent=2, default=str))
    return 0 if final.state == "done" else EXIT_NOT_DONE
