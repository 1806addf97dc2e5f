"""/v1/missions: accept, list, show, cancel, plan, progress events and exports."""

from __future__ import annotations

import json
import logging
import re
import sys
from collections.abc import AsyncIterator
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import EventSourceResponse, ServerSentEvent

from gcs.api.deps import Services, ServicesDep
from gcs.api.errors import ApiError, not_found
from gcs.api.guards import BODY_RESPONSES, ORIGIN_RESPONSES
from gcs.api.schemas import (
    ID_PATTERN,
    ErrorBody,
    Links,
    MissionAccepted,
    MissionList,
    MissionStatus,
    ProblemOut,
    Progress,
)
from gcs.api.streams import Snapshot, StreamSlot
from gcs.api.text import bad_character, content_disposition, download_name
from gcs.jobs import NotRunning, QueueFull
from gcs.jsontypes import JsonObject
from gcs.settings import hash_api_key
from gcs.store import IdempotencyConflict, JobRecord, MissionRecord, MissionSummary
from planner.model import Mission, Plan
from planner.validation import parse_mission_text

log = logging.getLogger("gcs.api")
router = APIRouter(prefix="/v1/missions", tags=["missions"])

MissionId = Annotated[str, Path(pattern=ID_PATTERN, description="Mission id (32 hex digits).")]
_TERMINAL = ("done", "failed", "cancelled")
_ERRORS: dict[int | str, JsonObject] = {
    401: {"model": ErrorBody, "description": "Missing or wrong API key."},
    404: {"model": ErrorBody, "description": "No such mission."},
    422: {"model": ErrorBody, "description": "Invalid request; every problem by JSON path."},
}

EXPORT_MEDIA = {
    "qgc-plan": ("application/json", "plan"),
    "wpl": ("text/plain", "waypoints"),
    "geojson": ("application/geo+json", "geojson"),
    "csv": ("text/csv", "csv"),
}


def links(mission_id: str) -> Links:
    base = f"/v1/missions/{mission_id}"
    return Links(
        self=base, plan=f"{base}/plan", events=f"{base}/events", view=f"/missions/{mission_id}/view",
        uploads=f"{base}/uploads",
    )


def status_of(mission: MissionSummary, job: JobRecord) -> MissionStatus:
    progress = None
    if job.state == "planning" and job.stage is not None:
        frac = min(1.0, job.done / job.total) if job.total > 0 else 0.0
        progress = Progress(done=job.done, total=job.total, fraction=round(frac, 4))
    return MissionStatus(
        id=mission.id, name=mission.name, status=job.state,
        stage=job.stage_index if job.stage is not None and job.state == "planning" else None,
        stage_name=job.stage if job.state == "planning" else None, progress=progress, reason=job.reason,
        attempts=job.attempts, stage_seconds=job.stage_seconds, created_at=mission.created_at,
        started_at=job.started_at, finished_at=job.finished_at, links=links(mission.id),
    )


def _mission_example() -> JsonObject:
    from planner.scenarios import generate

    return generate("demo", 1).model_dump(mode="json", by_alias=True)


@router.post(
    "",
    status_code=202,
    response_model=MissionAccepted,
    summary="Accept a mission for planning",
    responses={
        **_ERRORS,
        **BODY_RESPONSES,
        409: {"model": ErrorBody, "description": "Idempotency-Key reused with a different mission."},
        429: {"model": ErrorBody, "description": "Planning queue full; retry after Retry-After seconds."},
        503: {"model": ErrorBody, "description": "Planner not running."},
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Mission"}}},
        }
    },
)
async def create_mission(
    request: Request,
    response: Response,
    services: ServicesDep,
    idempotency_key: Annotated[
        str | None,
        Header(
            max_length=200, pattern=r"^[\x21-\x7e]+$",
            description="Any unique string; a retry with the same key returns the same mission.",
        ),
    ] = None,
) -> MissionAccepted:
    """Validate the mission (every problem by JSON path) and queue it; 202 with its status URL."""
    raw = await request.body()
    mission, body = await run_in_threadpool(_validated, raw, services)
    try:
        mission_rec, _, created = await run_in_threadpool(_accept, services, body, mission.name, idempotency_key)
    except IdempotencyConflict:
        raise ApiError(
            409, "idempotency_conflict", "this Idempotency-Key was used before with a different mission"
        ) from None
    except QueueFull as exc:
        raise ApiError(429, "queue_full", str(exc), headers={"Retry-After": "10"}) from None
    except NotRunning as exc:
        raise ApiError(503, "unavailable", str(exc), headers={"Retry-After": "5"}) from None
    if created:
        services.runner.notify()
    else:
        response.headers["Idempotent-Replayed"] = "true"
    url = links(mission_rec.id).self
    response.headers["Location"] = url
    # a replay answers what the first request was answered (a new mission is always 'queued'), not the
    # mission's state now: that is what GET status_url is for
    return MissionAccepted(id=mission_rec.id, status="queued", status_url=url, links=links(mission_rec.id))


_LONG_NUMBER = re.compile(rb"\d{%d,}" % (sys.get_int_max_str_digits() + 1))


def _validated(raw: bytes, services: ServicesDep) -> tuple[Mission, JsonObject]:
    """The mission of a POST body, or ApiError 422 with every problem by JSON path (the validator's, and
    ids or names outside the printable character set)."""
    try:
        report = parse_mission_text(raw, services.limits)
    except ValueError as exc:
        problem = _long_number(raw)
        if problem is None:
            log.exception("validator raised on a mission body")
            problem = ProblemOut(path="", kind="unreadable",
                                 message=f"mission could not be validated ({type(exc).__name__}); see the service log")
        raise ApiError(422, "invalid_mission", "the mission could not be validated", [problem]) from None
    except Exception as exc:  # a validator defect must still answer 4xx naming the input, never 500
        log.exception("validator raised on a mission body")
        problem = ProblemOut(path="", kind="unreadable",
                             message=f"mission could not be validated ({type(exc).__name__}); see the service log")
        raise ApiError(422, "invalid_mission", "the mission could not be validated", [problem]) from None
    problems = [ProblemOut(path=p.path, kind=p.kind, message=p.message) for p in report.errors or report.problems] \
        if not report.ok or report.mission is None else []
    body = report.mission.model_dump(mode="json", by_alias=True) if report.mission is not None else _decoded(raw)
    problems += text_problems(body)
    if problems or report.mission is None:
        n = len(problems)
        raise ApiError(422, "invalid_mission", f"the mission has {n} problem{'s' * (n != 1)}", problems)
    return report.mission, body


def _long_number(raw: bytes) -> ProblemOut | None:
    """Python refuses to read integers of more than ``sys.get_int_max_str_digits()`` digits; say so plainly."""
    m = _LONG_NUMBER.search(raw)
    if m is None:
        return None
    line = raw.count(b"\n", 0, m.start()) + 1
    column = m.start() - (raw.rfind(b"\n", 0, m.start()) + 1) + 1
    digits = len(m.group(0))
    return ProblemOut(path="", kind="too_large", message=f"the number at line {line} column {column} has {digits} "
                      f"digits; this service reads numbers of at most {sys.get_int_max_str_digits()} digits")


def _decoded(raw: bytes) -> JsonObject:
    """The body as JSON, for the id and name checks of a mission the validator refused ({} if unreadable)."""
    try:
        data = json.loads(raw)
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def text_problems(mission: JsonObject) -> list[ProblemOut]:
    """Every id and name of a mission (as JSON) outside the printable character set, by JSON path."""
    fields: list[tuple[str, object]] = [("name", mission.get("name"))]
    for key in ("tasks", "fleet", "obstacles"):
        items = mission.get(key)
        if isinstance(items, list):
            fields += [(f"{key}[{i}].id", item.get("id")) for i, item in enumerate(items) if isinstance(item, dict)]
    problems = []
    for path, value in fields:
        why = bad_character(value) if isinstance(value, str) else None
        if why:
            problems.append(ProblemOut(path=path, kind="bad_character", message=why))
    return problems


def _accept(
    services: ServicesDep, body: JsonObject, name: str, key: str | None
) -> tuple[MissionRecord, JobRecord, bool]:
    if key is not None:
        found = services.store.find_idempotent(key, body)
        if found is not None:
            return (*found, False)
    services.runner.check_capacity()
    return services.store.add_mission(body, name, key)


@router.get("", response_model=MissionList, summary="List missions, newest first", responses=_ERRORS)
def list_missions(
    services: ServicesDep,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> MissionList:
    rows = services.store.list_missions(limit, offset)
    return MissionList(
        items=[status_of(m, j) for m, j in rows], total=services.store.count_missions(), limit=limit, offset=offset
    )


@router.get("/{mission_id}", response_model=MissionStatus, summary="A mission's status", responses=_ERRORS)
async def get_mission(mission_id: MissionId, services: ServicesDep) -> MissionStatus:
    """The hot read (clients poll it): one prepared primary-key query, run on the loop without a thread hop."""
    found = services.store.mission_status(mission_id)
    if found is None:
        raise not_found("mission", mission_id)
    return status_of(*found)


@router.delete(
    "/{mission_id}",
    status_code=202,
    response_model=MissionStatus,
    summary="Cancel planning",
    responses={**_ERRORS, **ORIGIN_RESPONSES, 409: {"model": ErrorBody, "description": "The plan already ended."}},
)
def cancel_mission(mission_id: MissionId, services: ServicesDep) -> MissionStatus:
    """A queued mission is cancelled at once; a running plan stops at its next progress report."""
    before = services.store.job_of(mission_id)
    if before is None:
        raise not_found("mission", mission_id)
    if before.state in ("done", "failed"):
        raise ApiError(409, "already_ended", f"the plan already ended ({before.state}); nothing to cancel")
    services.store.request_cancel(mission_id)
    services.runner.cancel(mission_id)
    found = services.store.mission_status(mission_id)
    assert found is not None
    return status_of(*found)


def _plan_text(services: ServicesDep, mission_id: str) -> str:
    job = services.store.job_of(mission_id)
    if job is None:
        raise not_found("mission", mission_id)
    body = services.store.get_plan(mission_id)
    if body is None:
        detail = f" ({job.reason})" if job.reason else ""
        raise ApiError(409, "not_ready", f"the mission has no plan: it is {job.state}{detail}")
    return body


@router.get(
    "/{mission_id}/plan",
    response_model=Plan,
    summary="The plan (contract Plan JSON)",
    responses={**_ERRORS, 409: {"model": ErrorBody, "description": "Not planned (yet)."}},
)
def get_plan(mission_id: MissionId, services: ServicesDep) -> Response:
    return Response(_plan_text(services, mission_id), media_type="application/json")


@router.get(
    "/{mission_id}/mission",
    response_model=Mission,
    summary="The mission as accepted (defaults filled in)",
    responses=_ERRORS,
)
def get_mission_body(mission_id: MissionId, services: ServicesDep) -> Response:
    m = services.store.get_mission(mission_id)
    if m is None:
        raise not_found("mission", mission_id)
    return Response(m.body, media_type="application/json")


def _existing(mission_id: MissionId, services: ServicesDep) -> str:
    """Checked before a stream starts, so an unknown id is a plain 404 (a light query: no mission body)."""
    if services.store.mission_status(mission_id) is None:
        raise not_found("mission", mission_id)
    return mission_id


def stream_client(request: Request, services: ServicesDep) -> str:
    """Who holds a stream, for the per-client cap: the API key when keys are in use, else the address."""
    auth = request.headers.get("authorization", "")
    if services.settings.auth_required and auth[:7].lower() == "bearer ":
        return hash_api_key(auth[7:].strip())
    return request.client.host if request.client else "unknown"


async def _stream_slot(request: Request, services: ServicesDep) -> AsyncIterator[StreamSlot]:
    """A slot of the client's stream cap, held until the stream ends (the dependency exits after the
    response)."""
    slot = services.streams.acquire(stream_client(request, services))
    try:
        yield slot
    finally:
        slot.release()


def snapshots(services: Services, mission_ids: list[str]) -> dict[str, Snapshot]:
    """Missions' statuses as their event streams send them (read by the shared StatusFeed, off the loop)."""
    out = {}
    for mission_id, found in services.store.mission_statuses(mission_ids).items():
        status = status_of(*found)
        out[mission_id] = Snapshot(status.model_dump_json(), status.status in _TERMINAL)
    return out


@router.get(
    "/{mission_id}/events",
    response_class=EventSourceResponse,
    summary="Progress as server-sent events",
    responses={
        **_ERRORS,
        200: {"description": "'status' events carrying MissionStatus JSON, until the plan ends.",
              "content": {"text/event-stream": {"schema": {"type": "string"}}}},
        429: {"model": ErrorBody, "description": "This client has max_streams_per_client streams open."},
    },
)
async def mission_events(
    mission_id: Annotated[str, Depends(_existing)],
    slot: Annotated[StreamSlot, Depends(_stream_slot)],
    services: ServicesDep,
    max_seconds: Annotated[float, Query(gt=0, le=3600, description="End the stream after this long.")] = 900,
) -> AsyncIterator[ServerSentEvent]:
    """One 'status' event per change of state, stage or progress; the stream ends when the plan ends.

    Every stream of a mission is fed by one shared reader (``gcs.api.streams.StatusFeed``), so open
    streams cost the database and the event loop one read per watched mission per tick, not one each.
    """
    try:
        seq = 0
        async for snap in services.feed.follow(mission_id, max_seconds):
            seq += 1
            yield ServerSentEvent(event="status", id=str(seq), raw_data=snap.text)
    finally:
        slot.release()


@router.get(
    "/{mission_id}/export",
    summary="The plan as a QGC .plan, QGC WPL 110, GeoJSON or CSV file",
    responses={
        **_ERRORS,
        200: {"content": {m: {"schema": {"type": "string"}} for m, _ in EXPORT_MEDIA.values()},
              "description": "The exported file."},
        409: {"model": ErrorBody, "description": "Not planned (yet)."},
    },
)
def export_mission(
    mission_id: MissionId,
    services: ServicesDep,
    format: Annotated[Literal["qgc-plan", "wpl", "geojson", "csv"], Query(description="Export format.")],
    uav: Annotated[
        str | None,
        Query(max_length=64, description="The UAV whose mission to export (qgc-plan and wpl hold one vehicle)."),
    ] = None,
) -> Response:
    plan = Plan.model_validate_json(_plan_text(services, mission_id))
    from gcs.mavlink.export import PER_VEHICLE, export_plan

    rec = services.store.get_mission(mission_id)
    assert rec is not None
    mission = Mission.model_validate_json(rec.body)
    if uav is not None and uav not in {u.uav for u in plan.uavs}:
        message = f"uav {uav!r} is not in the plan (have: {', '.join(u.uav for u in plan.uavs)})"
        problem = ProblemOut(path="query:uav", kind="unknown_uav", message=message)
        raise ApiError(422, "cannot_export", message, [problem])
    try:
        text = export_plan(plan, mission, format, uav=uav)
    except ValueError as exc:
        path = "query:uav" if format in PER_VEHICLE else "query:format"
        problem = ProblemOut(path=path, kind="invalid", message=str(exc))
        raise ApiError(422, "cannot_export", str(exc), [problem]) from None
    media, ext = EXPORT_MEDIA[format]
    # the file of a per-vehicle format is named after its vehicle; a fleet-wide file holds every vehicle
    stem = f"{mission.name}-{uav}" if uav and format in PER_VEHICLE else mission.name
    disposition = content_disposition(download_name(stem, ext))
    return Response(text, media_type=media, headers={"Content-Disposition": disposition})
