"""/v1/missions/{id}/uploads: send a plan to the vehicles and verify it, per vehicle."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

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
from gcs.mavlink.states import VehicleActivity
from gcs.settings import ConfiguredVehicle
from gcs.store import UploadRecord, VehicleState
from planner.model import Mission, Plan

if TYPE_CHECKING:
    from gcs.mavlink.upload import VehicleLink as MavlinkLink

router = APIRouter(prefix="/v1/missions/{mission_id}/uploads", tags=["uploads"])

UploadId = Annotated[str, Path(pattern=ID_PATTERN, description="Upload id (32 hex digits).")]


def upload_status(rec: UploadRecord) -> UploadStatus:
    return UploadStatus(
        id=rec.id, mission_id=rec.mission_id, status=rec.state, reason=rec.reason,
        vehicles={uid: VehicleUpload.model_validate(v) for uid, v in rec.vehicles.items()},
        created_at=rec.created_at, finished_at=rec.finished_at,
    )


def _resolved(services: ServicesDep, link: VehicleLink) -> ConfiguredVehicle | None:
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
    # both halves are validated already (the request body, the settings): no second parse of the URL here
    return ConfiguredVehicle.model_construct(**spec)


def _link(services: ServicesDep, spec: ConfiguredVehicle) -> MavlinkLink:
    """The typed link the upload job opens, the signing key looked up by its name."""
    from gcs.mavlink.upload import VehicleLink as Link

    keys = services.settings.security.signing_keys
    return Link(url=spec.url, autopilot=spec.autopilot, backend=spec.backend, system_id=spec.system_id,
                signing_key=bytes.fromhex(keys[spec.signing_key]) if spec.signing_key is not None else None)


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
        key = spec.signing_key
        if key is not None and key not in services.settings.security.signing_keys:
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


_START_ERRORS = {**_ERRORS, **BODY_RESPONSES, 409: {"model": ErrorBody, "description": "The mission has no plan yet."}}


@router.post("", status_code=202, response_model=UploadAccepted, responses=_START_ERRORS,
             summary="Upload the plan to the vehicles (and verify it by download)")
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
    specs = {uid: _resolved(services, link) for uid, link in body.vehicles.items()}
    # an idle UAV has nothing to fly: it is reported 'idle', not uploaded
    links = {uid: _link(services, spec) for uid, spec in specs.items() if uid in flying and spec is not None}
    initial: dict[str, VehicleState] = {
        uid: {"state": (VehicleActivity.PENDING if uid in flying else VehicleActivity.IDLE).value, "items_sent": 0,
              "items_verified": 0, "items_total": 0, "error": None, "url": spec.url if spec else None}
        for uid, spec in specs.items()
    }
    up = services.store.add_upload(mission_id, body.model_dump(mode="json"), initial,  # held by this replica
                                   owner=services.uploads.owner, lease_s=services.uploads.lease_seconds)
    services.uploads.submit(up.id, plan, mission, links)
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
