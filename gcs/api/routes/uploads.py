"""/v1/missions/{id}/uploads: send a plan to the vehicles and verify it, per vehicle."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Response

from gcs.api.deps import ServicesDep
from gcs.api.errors import ApiError, not_found
from gcs.api.guards import BODY_RESPONSES
from gcs.api.routes.missions import _ERRORS, MissionId, _plan_text
from gcs.api.schemas import (
    ID_PATTERN,
    ErrorBody,
    ProblemOut,
    UploadAccepted,
    UploadList,
    UploadRequest,
    UploadStatus,
    VehicleLink,
    VehicleUpload,
)
from gcs.store import UploadRecord
from planner.model import Mission, Plan

router = APIRouter(prefix="/v1/missions/{mission_id}/uploads", tags=["uploads"])

UploadId = Annotated[str, Path(pattern=ID_PATTERN, description="Upload id (32 hex digits).")]


def upload_status(rec: UploadRecord) -> UploadStatus:
    return UploadStatus(
        id=rec.id, mission_id=rec.mission_id, status=rec.state, reason=rec.reason,
        vehicles={uid: VehicleUpload.model_validate(v) for uid, v in rec.vehicles.items()},
        created_at=rec.created_at, finished_at=rec.finished_at,
    )


def _resolved(services: ServicesDep, link: VehicleLink) -> dict[str, Any] | None:
    """The link to open for one UAV: the request's, completed by the configured vehicle it names (by name
    or by URL) where the request leaves a field unset; None for an unknown vehicle name."""
    if link.vehicle is not None:
        entry = services.vehicles.get(link.vehicle)
        if entry is None:
            return None
    else:
        entry = services.vehicles.by_url(str(link.url))
    spec = link.model_dump(exclude={"vehicle"})
    if entry is not None:
        spec.update({k: v for k, v in entry.model_dump().items() if k not in link.model_fields_set})
        spec["url"] = entry.url
    return spec


def _problems(services: ServicesDep, req: UploadRequest, plan: Plan) -> list[ProblemOut]:
    """Everything wrong with the vehicle list, by JSON path (checked before anything is sent)."""
    problems: list[ProblemOut] = []
    planned = {u.uav for u in plan.uavs}
    flying = {u.uav for u in plan.uavs if u.tasks}
    for uid, link in req.vehicles.items():
        path = f"vehicles.{uid}"
        if uid not in planned:
            problems.append(ProblemOut(path=path, kind="unknown_uav",
                                       message=f"UAV {uid!r} is not in the plan ({', '.join(sorted(planned))})"))
        spec = _resolved(services, link)
        if spec is None:
            known = ", ".join(services.vehicles.names()) or "none are configured"
            problems.append(ProblemOut(path=f"{path}.vehicle", kind="unknown",
                                       message=f"no vehicle named {link.vehicle!r} ({known})"))
            continue
        key = spec.get("signing_key")
        if key is not None and key not in services.settings.signing_keys:
            problems.append(ProblemOut(path=f"{path}.signing_key", kind="unknown_key",
                                       message=f"no signing key named {key!r} is configured"))
        if link.url is not None:
            refusal = services.link_policy.check(link.url)
            if refusal is not None:
                problems.append(ProblemOut(path=f"{path}.url", kind=refusal.kind, message=refusal.message))
    for uid in sorted(flying - set(req.vehicles)):
        problems.append(ProblemOut(path=f"vehicles.{uid}", kind="missing",
                                   message=f"UAV {uid!r} has tasks in the plan but no vehicle was given"))
    return problems


@router.post(
    "",
    status_code=202,
    response_model=UploadAccepted,
    summary="Upload the plan to the vehicles (and verify it by download)",
    responses={**_ERRORS, **BODY_RESPONSES, 409: {"model": ErrorBody, "description": "The mission has no plan yet."}},
)
def start_upload(
    mission_id: MissionId, body: UploadRequest, services: ServicesDep, response: Response
) -> UploadAccepted:
    plan = Plan.model_validate_json(_plan_text(services, mission_id))
    problems = _problems(services, body, plan)
    if problems:
        n = len(problems)
        raise ApiError(422, "invalid_upload", f"the upload request has {n} problem{'s' * (n != 1)}", problems)
    rec = services.store.get_mission(mission_id)
    assert rec is not None
    mission = Mission.model_validate_json(rec.body)
    flying = {u.uav for u in plan.uavs if u.tasks}
    vehicles: dict[str, dict[str, Any]] = {}
    specs = {uid: _resolved(services, link) or {} for uid, link in body.vehicles.items()}
    for uid, spec in specs.items():
        if uid not in flying:
            continue  # an idle UAV has nothing to fly: it is reported 'idle', not uploaded
        if spec["signing_key"] is not None:
            spec["signing_key_hex"] = services.settings.signing_keys[spec["signing_key"]]
        vehicles[uid] = spec
    initial = {uid: {"state": "pending" if uid in flying else "idle", "items_sent": 0, "items_verified": 0,
                     "items_total": 0, "error": None, "url": specs[uid].get("url")} for uid in body.vehicles}
    up = services.store.add_upload(mission_id, body.model_dump(mode="json"), initial,  # held by this replica
                                   owner=services.uploads.owner, lease_s=services.uploads.lease_seconds)
    services.uploads.submit(up.id, plan, mission, vehicles)
    url = f"/v1/missions/{mission_id}/uploads/{up.id}"
    response.headers["Location"] = url
    return UploadAccepted(id=up.id, status="queued", status_url=url)


@router.get("", response_model=UploadList, summary="Uploads of a mission", responses=_ERRORS)
def list_uploads(mission_id: MissionId, services: ServicesDep) -> UploadList:
    if services.store.get_mission(mission_id) is None:
        raise not_found("mission", mission_id)
    return UploadList(items=[upload_status(u) for u in services.store.list_uploads(mission_id)])


@router.get("/{upload_id}", response_model=UploadStatus, summary="Per-vehicle upload state", responses=_ERRORS)
def get_upload(mission_id: MissionId, upload_id: UploadId, services: ServicesDep) -> UploadStatus:
    rec = services.store.get_upload(mission_id, upload_id)
    if rec is None:
        raise not_found("upload", upload_id)
    return upload_status(rec)
