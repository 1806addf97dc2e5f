"""Pre-flight checks of one vehicle, each refusal by name, from the vehicle's own messages and read-back.

``no_link`` (no HEARTBEAT), ``armed`` (already armed: in flight or about to be), ``no_gps_fix``,
``no_home`` / ``home_far`` (HOME_POSITION against the plan's depot), ``battery_unknown`` /
``battery_low`` (enough for the route's duration with the reserve left), ``not_uploaded`` (the mission
read back from the vehicle is not this plan's, compared item by item under the autopilot's rules).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

from gcs.flights.settings import FlightSettings
from gcs.jsontypes import JsonObject
from gcs.mavlink.builder import BuildOptions, MissionBuildError, build_mission
from gcs.mavlink.items import Autopilot, MissionItem, MissionType, compare_plans
from gcs.mavlink.protocol import LinkTiming, MissionClient, MissionProtocolError
from gcs.mavlink.upload import home_distance
from gcs.vehicles.hub import SharedLink
from gcs.vehicles.state import LiveState
from planner.model import Mission, UavPlan


@dataclass
class CheckResult:
    uav: str
    vehicle: str
    autopilot: Autopilot | None
    refusals: list[dict[str, str]] = field(default_factory=list)
    passed: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    plan_hash: str | None = None
    plan_id: int | None = None

    @property
    def ok(self) -> bool:
        return not self.refusals

    def refuse(self, check: str, message: str) -> None:
        self.refusals.append({"check": check, "message": message})

    def as_dict(self) -> JsonObject:
        return {"vehicle": self.vehicle, "autopilot": self.autopilot, "ok": self.ok, "refusals": self.refusals,
                "passed": self.passed, "notes": self.notes, "plan_hash": self.plan_hash, "plan_id": self.plan_id}


def items_hash(items: list[MissionItem]) -> str:
    """sha256 of the items' fields as the vehicle stores them (what the read-back compared)."""
    rows = [[i.seq, i.frame, i.command, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z] for i in items]
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16]


def check_vehicle(uav: UavPlan, mission: Mission, vehicle: str, link: SharedLink, settings: FlightSettings,
                  autopilot: Autopilot | None, build: BuildOptions, mode: str = "mission") -> CheckResult:
    """Every pre-flight check of one vehicle (all of them, so every refusal is named at once). Trajectory
    mode flies no uploaded mission: there the upload is not checked."""
    state = link.snapshot()
    ap = autopilot or state.autopilot
    res = CheckResult(uav.uav, vehicle, ap)
    if not link.connected:
        res.refuse("no_link", f"no HEARTBEAT from system {state.system_id} on {link.entry.spec.url} for "
                   f"{settings.lost_after:g} s" + (f" ({link.error})" if link.error else ""))
        return res
    res.passed.append("link")
    _state_checks(res, uav, mission, state, settings)
    if ap is None:
        res.refuse("no_autopilot", "the vehicle's HEARTBEAT names no autopilot this GCS flies (PX4 / ArduPilot)")
        return res
    if mode == "trajectory":
        return res
    try:
        built = build_mission(uav, mission, ap, build)
    except MissionBuildError as exc:
        res.refuse("not_uploaded", f"this plan cannot be built for the vehicle: {exc}")
        return res
    tap = link.tap()
    try:
        client = MissionClient(tap, state.system_id, 1, LinkTiming())
        got = client.download(MissionType.MISSION)
        res.plan_id = client.last_count_opaque_id or None
    except MissionProtocolError as exc:
        res.refuse("not_uploaded", f"the vehicle's mission could not be read back: {exc}")
        return res
    finally:
        tap.close()
    diff = compare_plans(built.items, got, ap)
    if diff is not None:
        res.refuse("not_uploaded", f"the vehicle does not hold this plan's mission ({len(got)} items read back, "
                   f"{len(built.items)} expected: {diff}); upload and verify it first")
    else:
        res.passed.append("uploaded")
        res.plan_hash = items_hash(got)
    return res


def _state_checks(res: CheckResult, uav: UavPlan, mission: Mission, state: LiveState, settings: FlightSettings) -> None:
    if state.armed:
        res.refuse("armed", f"the vehicle is already armed (mode {state.mode}): in flight or about to be")
    else:
        res.passed.append("disarmed")
    if state.gps_fix is None:
        res.refuse("no_gps_fix", "the vehicle reports no GPS (GPS_RAW_INT)")
    elif state.gps_fix < settings.min_gps_fix:
        res.refuse("no_gps_fix", f"GPS fix type {state.gps_fix} (needs >= {settings.min_gps_fix})")
    else:
        res.passed.append("gps")
    depot = _depot(mission)
    if state.home is None:
        res.refuse("no_home", "the vehicle reports no home position (HOME_POSITION)")
    else:
        d = home_distance(state.home, depot)
        if d > settings.home_limit:
            res.refuse("home_far", f"the vehicle's home is {d:.0f} m from the plan's depot (limit "
                       f"{settings.home_limit:g} m)")
        else:
            res.passed.append("home")
    own = next((u for u in mission.fleet if u.id == uav.uav), None)
    traj = uav.trajectory
    duration = float(traj.t[-1] - traj.t[0]) if traj is not None else uav.realised_duration
    need = 100.0 * duration / own.endurance if own is not None and own.endurance > 0 else 0.0
    if state.battery_remaining is None:
        if settings.battery_unknown == "refuse":
            res.refuse("battery_unknown", "the vehicle reports no battery level (SYS_STATUS / BATTERY_STATUS)")
        else:
            res.notes.append("battery not checked: the vehicle reports no level")
    elif state.battery_remaining - settings.battery_reserve < need:
        res.refuse("battery_low", f"battery {state.battery_remaining:.0f} %: the route takes {duration:.0f} s = "
                   f"{need:.0f} % of the endurance, plus a reserve of {settings.battery_reserve:g} %")
    else:
        res.passed.append("battery")


def _depot(mission: Mission) -> tuple[float, float, float]:
    import numpy as np

    from gcs.mavlink.geodesy import LocalFrame

    g = LocalFrame.of(mission.origin).to_geodetic(np.asarray(mission.depot.position, dtype=np.float64))
    return float(g[0]), float(g[1]), float(g[2])
