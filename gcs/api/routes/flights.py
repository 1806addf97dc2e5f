"""/v1/missions/{id}/flights: fly a planned, uploaded mission on the deployment's vehicles, watch it, stop it."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, ConfigDict, Field

from gcs.api.deps import ServicesDep
from gcs.api.errors import ApiError, not_found
from gcs.api.figure import figures_json
from gcs.api.guards import BODY_RESPONSES
from gcs.api.routes.missions import _ERRORS, MissionId, _plan_text, _stream_slot
from gcs.api.schemas import ID_PATTERN, ErrorBody, ProblemOut
from gcs.api.streams import StreamSlot
from gcs.flights.checks import CheckResult, check_vehicle
from gcs.flights.report import tracks_csv, tracks_geojson
from gcs.flights.runner import new_vehicle_flights
from gcs.flights.service import FleetOps, fleet_ops
from gcs.flights.store import ACTIVE_FLIGHT_STATES, FlightRecord
from gcs.jsontypes import JsonObject
from gcs.mavlink.builder import BuildOptions
from planner.model import Mission, Plan

router = APIRouter(prefix="/v1/missions/{mission_id}/flights", tags=["flights"])
OpsDep = Annotated[FleetOps, Depends(fleet_ops)]
FlightId = Annotated[str, Path(pattern=ID_PATTERN, description="Flight id (32 hex digits).")]


class FlightVehicle(BaseModel):
    model_config = ConfigDict(extra="forbid")

    vehicle: str = Field(min_length=1, max_length=64, description="A configured or registered vehicle's name.")
    autopilot: Literal["px4", "ardupilot"] | None = Field(
        None, description="Override of the personality its HEARTBEAT (or its configuration) gives.")


class FlightRequest(BaseModel):
    """POST /v1/missions/{id}/flights."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"mode": "mission", "vehicles": {"uav1": {"vehicle": "copter-1"}}}]})

    vehicles: dict[str, FlightVehicle] = Field(min_length=1, max_length=256, description="Planned UAV id -> vehicle.")
    mode: Literal["mission", "trajectory"] = Field(
        "mission", description="mission: each vehicle's uploaded mission started at its planned departure; "
        "trajectory: the plan's trajectories streamed as setpoints on one clock (its timing kept exactly; no "
        "upload needed).")
    time_scale: float = Field(1.0, gt=0, le=100, description="Mission seconds per wall second (a sped-up SITL).")
    speeds: Literal["mean", "model"] = Field("mean", description="The build option the mission was uploaded with.")
    replan: bool | None = Field(None, description="Re-plan a dropped vehicle's tasks (default: the flights.replan "
                                                  "setting).")


class AbortRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    vehicles: list[str] | None = Field(None, description="UAV ids to abort (default: all).")
    action: Literal["rtl", "land", "hold"] = "rtl"
    replan: bool = Field(False, description="Re-plan the aborted vehicles' unserved tasks onto the others.")


class FlightStatus(BaseModel):
    id: str
    mission_id: str
    mode: str
    state: str
    reason: str | None
    mission_time: float | None = Field(description="Seconds on the mission clock now (None before the start).")
    t0: float | None
    time_scale: float
    vehicles: JsonObject
    checks: JsonObject | None = None
    events: list[JsonObject] = Field(default_factory=list)
    replans: int = Field(0, description="Re-plans made so far (the flight's figure shows the plan flown now).")
    created_at: float
    finished_at: float | None
    owner: str | None


class FlightList(BaseModel):
    items: list[FlightStatus]


def status_of(ops: FleetOps, rec: FlightRecord, events: bool = True) -> FlightStatus:
    live = ops.runner.get(rec.id)
    tau = None if rec.t0 is None else round(((rec.finished_at or time.time()) - rec.t0) * rec.time_scale, 2)
    if live is not None:
        with live.lock:
            vehicles = {u: v.as_dict() for u, v in live.vehicles.items()}
        state, replans = live.state, len(live.replans)
    else:
        vehicles, state, replans = rec.vehicles, rec.state, len((rec.report or {}).get("replans", []))
    evs = [{"at": e.at, "uav": e.uav, "kind": e.kind, "message": e.message} for e in ops.fstore.events(rec.id)] \
        if events else []
    return FlightStatus(id=rec.id, mission_id=rec.mission_id, mode=rec.mode, state=state, reason=rec.reason,
                        mission_time=tau, t0=rec.t0, time_scale=rec.time_scale, vehicles=vehicles,
                        checks=rec.request.get("checks"), events=evs, replans=replans, created_at=rec.created_at,
                        finished_at=rec.finished_at, owner=rec.lease_owner)


def _problems(ops: FleetOps, body: FlightRequest, plan: Plan) -> list[ProblemOut]:
    problems: list[ProblemOut] = []
    planned = {u.uav: u for u in plan.uavs}
    flying = {u.uav for u in plan.uavs if u.tasks}
    seen: dict[str, str] = {}
    for uid, fv in body.vehicles.items():
        path = f"vehicles.{uid}"
        if uid not in planned:
            problems.append(ProblemOut(path=path, kind="unknown_uav",
                                       message=f"UAV {uid!r} is not in the plan ({', '.join(sorted(planned))})"))
        elif planned[uid].trajectory is None:
            problems.append(ProblemOut(path=path, kind="no_trajectory", message=f"UAV {uid!r} has no trajectory"))
        if ops.hub.entry(fv.vehicle) is None:
            problems.append(ProblemOut(path=f"{path}.vehicle", kind="unknown", message=(
                f"no vehicle named {fv.vehicle!r} ({', '.join(ops.hub.names()) or 'none are configured'})")))
        if fv.vehicle in seen:
            problems.append(ProblemOut(path=f"{path}.vehicle", kind="duplicate",
                                       message=f"vehicle {fv.vehicle!r} is already UAV {seen[fv.vehicle]!r}"))
        seen.setdefault(fv.vehicle, uid)
    for uid in sorted(flying - set(body.vehicles)):
        problems.append(ProblemOut(path=f"vehicles.{uid}", kind="missing",
                                   message=f"UAV {uid!r} has tasks in the plan but no vehicle was given"))
    return problems


def _busy(ops: FleetOps, names: set[str]) -> list[str]:
    """Vehicles of the request already in an active flight (of any mission)."""
    busy = []
    for flight in list(ops.runner.flights.values()):
        for v in flight.vehicles.values():
            if v.vehicle in names and flight.state in ACTIVE_FLIGHT_STATES:
                busy.append(v.vehicle)
    return busy


@router.post(
    "", status_code=202, response_model=FlightStatus, summary="Pre-flight checks, then a synchronised start",
    responses={**_ERRORS, **BODY_RESPONSES,
               409: {"model": ErrorBody, "description": "Not planned, a vehicle busy, or a pre-flight check refused "
                                                        "(each refusal named by vehicle and check)."}},
)
def start_flight(mission_id: MissionId, body: FlightRequest, services: ServicesDep, ops: OpsDep,
                 response: Response) -> FlightStatus:
    plan_text = _plan_text(services, mission_id)
    plan = Plan.model_validate_json(plan_text)
    problems = _problems(ops, body, plan)
    if problems:
        n = len(problems)
        raise ApiError(422, "invalid_flight", f"the flight request has {n} problem{'s' * (n != 1)}", problems)
    busy = _busy(ops, {fv.vehicle for fv in body.vehicles.values()})
    if busy:
        raise ApiError(409, "vehicle_busy", f"already flying: {', '.join(sorted(set(busy)))}")
    rec = services.store.get_mission(mission_id)
    assert rec is not None
    mission = Mission.model_validate_json(rec.body)
    uavs = {u.uav: u for u in plan.uavs}
    build = BuildOptions(speeds=body.speeds)

    def check(uid: str) -> CheckResult:
        fv = body.vehicles[uid]
        link = ops.hub.link(fv.vehicle)
        assert link is not None
        ap = fv.autopilot or (ops.hub.get(fv.vehicle).autopilot if ops.hub.get(fv.vehicle) else None)  # type: ignore[union-attr]
        return check_vehicle(uavs[uid], mission, fv.vehicle, link, ops.settings, ap, build, body.mode)

    with ThreadPoolExecutor(max_workers=min(16, len(body.vehicles))) as pool:
        results = dict(zip(body.vehicles, pool.map(check, list(body.vehicles)), strict=True))
    checks = {u: r.as_dict() for u, r in results.items()}
    request = {**body.model_dump(mode="json"), "checks": checks,
               "path_db_dir": str(services.settings.planning.path_db_dir)}
    chosen = {u: (body.vehicles[u].vehicle, r.autopilot or "px4") for u, r in results.items()}
    vehicles = new_vehicle_flights(plan, chosen)
    refused = [ProblemOut(path=f"vehicles.{u}", kind=f["check"], message=f"{body.vehicles[u].vehicle}: {f['message']}")
               for u, r in results.items() for f in r.refusals]
    flight = ops.fstore.add(mission_id, body.mode, request, vehicles, plan_text, body.time_scale,
                            ops.runner.owner, ops.runner.lease_seconds)
    url = f"/v1/missions/{mission_id}/flights/{flight.id}"
    if refused:
        ops.fstore.update(flight.id, state="refused", finished_at=time.time(),
                          reason="; ".join(f"{p.path}: {p.kind}" for p in refused))
        raise ApiError(409, "preflight_refused", f"pre-flight checks refused {len({p.path for p in refused})} "
                       f"vehicle(s); nothing was armed (flight {flight.id})", refused, headers={"Location": url})
    ops.runner.launch(flight, plan, mission)
    response.headers["Location"] = url
    return status_of(ops, flight, events=False)


@router.get("", response_model=FlightList, summary="Flights of a mission", responses=_ERRORS)
def list_flights(mission_id: MissionId, services: ServicesDep, ops: OpsDep) -> FlightList:
    if services.store.get_mission(mission_id) is None:
        raise not_found("mission", mission_id)
    return FlightList(items=[status_of(ops, r, events=False) for r in ops.fstore.of_mission(mission_id)])


def _flight(ops: FleetOps, mission_id: str, flight_id: str) -> FlightRecord:
    rec = ops.fstore.get(flight_id, mission_id)
    if rec is None:
        raise not_found("flight", flight_id)
    return rec


def _existing_flight(mission_id: MissionId, flight_id: FlightId, ops: OpsDep) -> str:
    """404 before a stream starts (an error inside a started stream would break it, not answer it)."""
    _flight(ops, mission_id, flight_id)
    return flight_id


@router.get("/{flight_id}", response_model=FlightStatus, summary="A flight's state, per vehicle", responses=_ERRORS)
def get_flight(mission_id: MissionId, flight_id: FlightId, ops: OpsDep) -> FlightStatus:
    return status_of(ops, _flight(ops, mission_id, flight_id))


@router.post(
    "/{flight_id}/abort", summary="RTL or LAND now, confirmed from the vehicles' modes",
    responses={**_ERRORS, **BODY_RESPONSES,
               409: {"model": ErrorBody, "description": "The flight is not active here."}},
)
def abort_flight(mission_id: MissionId, flight_id: FlightId, body: AbortRequest, ops: OpsDep) -> JsonObject:
    rec = _flight(ops, mission_id, flight_id)
    live = ops.runner.get(flight_id)
    if live is None:
        if rec.state in ACTIVE_FLIGHT_STATES:
            raise ApiError(409, "not_owner", f"flight {flight_id} is monitored by another replica ({rec.lease_owner})")
        raise ApiError(409, "not_active", f"flight {flight_id} is {rec.state}")
    unknown = [u for u in body.vehicles or [] if u not in live.vehicles]
    if unknown:
        raise ApiError(422, "invalid_abort", "unknown vehicles", [
            ProblemOut(path=f"vehicles[{i}]", kind="unknown_uav", message=f"UAV {u!r} is not in this flight")
            for i, u in enumerate(body.vehicles or []) if u in unknown])
    results = live.abort(set(body.vehicles) if body.vehicles is not None else None, body.action, body.replan)
    return {"action": body.action, "vehicles": results}


@router.get("/{flight_id}/report", summary="Flown against planned: deviation, timing, separation, clearance",
            responses=_ERRORS)
def flight_report_route(mission_id: MissionId, flight_id: FlightId, ops: OpsDep) -> JsonObject:
    rec = _flight(ops, mission_id, flight_id)
    live = ops.runner.get(flight_id)
    if live is not None:
        return {"final": False, **live.report()}
    if rec.report is None:
        raise ApiError(409, "no_report", f"flight {flight_id} is {rec.state} and has no report")
    return {"final": True, **rec.report}


@router.get("/{flight_id}/figure", summary="The monitor's figures (plotly JSON) of the plan this flight flies now",
            responses=_ERRORS)
def flight_figure(mission_id: MissionId, flight_id: FlightId, services: ServicesDep, ops: OpsDep) -> Response:
    rec = _flight(ops, mission_id, flight_id)
    live = ops.runner.get(flight_id)
    plan = live.plan if live is not None else Plan.model_validate_json(rec.plan or _plan_text(services, mission_id))
    body = services.store.get_mission(mission_id)
    if body is None:
        raise not_found("mission", mission_id)
    return Response(figures_json(plan, Mission.model_validate_json(body.body)), media_type="application/json")


@router.get("/{flight_id}/tracks", summary="The flown tracks (CSV or GeoJSON), from the vehicles' own positions",
            responses={**_ERRORS, 200: {"content": {"text/csv": {}, "application/geo+json": {}}}})
def flight_tracks(mission_id: MissionId, flight_id: FlightId, ops: OpsDep,
                  format: Annotated[Literal["csv", "geojson", "json"], Query()] = "geojson",
                  since: Annotated[int, Query(ge=0, description="Only samples after this sample id (json).")] = 0,
                  ) -> Response:
    _flight(ops, mission_id, flight_id)
    rows = ops.fstore.samples(flight_id, since)
    samples = [s for _, s in rows]
    if format == "csv":
        return Response(tracks_csv(samples), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="flight-{flight_id}.csv"'})
    if format == "json":
        import json

        last = rows[-1][0] if rows else since
        return Response(json.dumps({"last": last, "samples": [s.__dict__ for s in samples]}),
                        media_type="application/json")
    return Response(tracks_geojson(samples, flight_id), media_type="application/geo+json",
                    headers={"Content-Disposition": f'attachment; filename="flight-{flight_id}.geojson"'})


@router.get(
    "/{flight_id}/events", response_class=EventSourceResponse, summary="The flight's status as server-sent events",
    responses={**_ERRORS, 200: {"description": "'flight' events carrying FlightStatus JSON (1 a s) until it ends.",
                                "content": {"text/event-stream": {"schema": {"type": "string"}}}},
               429: {"model": ErrorBody, "description": "Too many streams open."}},
)
async def flight_events(
    request: Request, flight_id: Annotated[str, Depends(_existing_flight)], ops: OpsDep,
    slot: Annotated[StreamSlot, Depends(_stream_slot)],
    max_seconds: Annotated[float, Query(gt=0, le=3600)] = 900,
) -> AsyncIterator[ServerSentEvent]:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + max_seconds
    seq = 0
    try:
        while loop.time() < deadline and not await request.is_disconnected():
            rec = await asyncio.to_thread(ops.fstore.get, flight_id)
            if rec is None:
                return
            st = await asyncio.to_thread(status_of, ops, rec, False)
            seq += 1
            yield ServerSentEvent(event="flight", id=str(seq), raw_data=st.model_dump_json())
            if st.state not in ACTIVE_FLIGHT_STATES:
                return
            await asyncio.sleep(1.0)
    finally:
        slot.release()
