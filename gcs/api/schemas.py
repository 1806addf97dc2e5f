"""Request and response bodies of the REST API (kept apart from the planner's domain types)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic.config import JsonDict

from gcs.api.text import bad_character
from gcs.mavlink.states import PartState, UploadState, VehicleActivity

MissionState = Literal["queued", "planning", "done", "failed", "cancelled"]
UploadJobState = Literal["queued", "running", "done", "failed"]
"""Where an upload job is (the vehicles' own states are gcs.mavlink.states' UploadState / VehicleActivity)."""

ID_PATTERN = r"^[0-9a-f]{32}$"
_LINK_SCHEMES = ("udpin", "udpout", "tcpout", "tcp", "serial")


class ProblemOut(BaseModel):
    """One thing wrong with a request: where (JSON path), what kind, and a sentence for a person."""

    path: str = Field(description="JSON path of the offending field ('' for the whole body).")
    kind: str = Field(description="Machine-readable kind, e.g. 'missing', 'out_of_bounds'.")
    message: str


class ErrorBody(BaseModel):
    """Every error the API returns: a code, a sentence, and (for bad input) each problem by path."""

    error: str = Field(description="Machine-readable code, e.g. 'invalid_mission', 'not_found'.")
    message: str
    problems: list[ProblemOut] = Field(default_factory=list)

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "error": "invalid_mission",
                    "message": "the mission has 1 problem",
                    "problems": [
                        {"path": "tasks[0].position", "kind": "out_of_bounds",
                         "message": "task t01 at (1200, 830, 40) is outside bounds"}
                    ],
                }
            ]
        }
    )


_EXAMPLE_ID = "3e6b14a3897e4f33954c2084c320e413"
_EXAMPLE_LINKS: JsonDict = {
    "self": f"/v1/missions/{_EXAMPLE_ID}", "plan": f"/v1/missions/{_EXAMPLE_ID}/plan",
    "events": f"/v1/missions/{_EXAMPLE_ID}/events", "view": f"/missions/{_EXAMPLE_ID}/view",
    "uploads": f"/v1/missions/{_EXAMPLE_ID}/uploads",
}


class Links(BaseModel):
    self: str
    plan: str
    events: str
    view: str
    uploads: str


class Progress(BaseModel):
    done: int
    total: int
    fraction: float = Field(ge=0, le=1)


class MissionAccepted(BaseModel):
    """Answer to POST /v1/missions: the mission is stored and queued for planning."""

    id: str
    status: MissionState
    status_url: str
    links: Links

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "3e6b14a3897e4f33954c2084c320e413",
                    "status": "queued",
                    "status_url": "/v1/missions/3e6b14a3897e4f33954c2084c320e413",
                    "links": _EXAMPLE_LINKS,
                }
            ]
        }
    )


class MissionStatus(BaseModel):
    """Where a mission is: queued, planning stage k with progress, done, failed with reason, cancelled."""

    id: str
    name: str
    status: MissionState
    stage: int | None = Field(None, description="Planning stage k (1 paths, 2 fleet, 3 smoothing).")
    stage_name: str | None = None
    progress: Progress | None = None
    reason: str | None = Field(None, description="Why it failed or was cancelled ('interrupted' after a crash).")
    attempts: int = 0
    stage_seconds: dict[str, float] = Field(default_factory=dict)
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    links: Links

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "3e6b14a3897e4f33954c2084c320e413", "name": "demo", "status": "planning",
                    "stage": 1, "stage_name": "stage1", "progress": {"done": 12, "total": 72, "fraction": 0.1667},
                    "reason": None, "attempts": 1, "stage_seconds": {}, "created_at": 1797055341.09,
                    "started_at": 1797055341.10, "finished_at": None,
                    "links": _EXAMPLE_LINKS,
                }
            ]
        }
    )


class MissionList(BaseModel):
    items: list[MissionStatus]
    total: int
    limit: int
    offset: int


class VehicleLink(BaseModel):
    """How to reach one UAV: a configured vehicle by name, or a MAVSDK-style connection URL (the service
    opens only links its deployment allows: see the security section of docs/service.md)."""

    model_config = ConfigDict(extra="forbid")

    vehicle: str | None = Field(
        None, max_length=64,
        description="Name of a vehicle configured on the server (its link and settings are the operator's).",
        examples=["copter-7"],
    )
    url: str | None = Field(
        None,
        max_length=200,
        description="udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT (IPv4 inside the server's "
        "vehicle_networks, loopback by default; port 1-65535; never 0.0.0.0) or serial:///dev/X:BAUD "
        "(serial devices only where the operator allowed them).",
        examples=["udpout://127.0.0.1:14540"],
    )
    autopilot: Literal["px4", "ardupilot"] | None = Field(
        None, description="Autopilot personality (default: the configured vehicle's, else the mission's UAV setting)."
    )
    backend: Literal["pymavlink", "mavsdk"] = Field("pymavlink", description="Protocol client to use.")
    signing_key: str | None = Field(
        None, pattern=r"^[A-Za-z0-9_.-]{1,64}$",
        description="Name of a MAVLink 2 signing key configured on the server (never the key itself).",
    )
    system_id: int = Field(1, ge=1, le=255, description="MAVLink system id of the vehicle.")

    @field_validator("url")
    @classmethod
    def _scheme(cls, v: str | None) -> str | None:
        if v is None:
            return v
        scheme, sep, _ = v.partition("://")
        if not sep or scheme not in _LINK_SCHEMES:
            raise ValueError(f"connection URL must start with one of {', '.join(s + '://' for s in _LINK_SCHEMES)}")
        return v

    @field_validator("vehicle")
    @classmethod
    def _name(cls, v: str | None) -> str | None:
        why = bad_character(v) if v is not None else None
        if why:
            raise ValueError(f"vehicle name {v!r}: {why}")
        return v

    @model_validator(mode="after")
    def _one_way(self) -> VehicleLink:
        if (self.vehicle is None) == (self.url is None):
            raise ValueError("give either 'vehicle' (a configured vehicle's name) or 'url', not both or neither")
        return self


class UploadRequest(BaseModel):
    """POST /v1/missions/{id}/uploads: which vehicle each planned UAV is."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"vehicles": {
                    "uav1": {"url": "udpout://127.0.0.1:14540", "autopilot": "px4"},
                    "uav2": {"url": "udpout://127.0.0.1:14541", "autopilot": "ardupilot", "signing_key": "fleet-a"},
                }}
            ]
        },
    )

    vehicles: dict[str, VehicleLink] = Field(min_length=1, max_length=256)

    @field_validator("vehicles")
    @classmethod
    def _ids(cls, v: dict[str, VehicleLink]) -> dict[str, VehicleLink]:
        for uid in v:
            why = bad_character(uid)
            if why or not 1 <= len(uid) <= 64:
                raise ValueError(f"UAV id {uid!r} must be 1 to 64 characters of printable text"
                                 + (f": {why}" if why else ""))
        return v


class PartOut(BaseModel):
    """What the vehicle holds of one plan type, or of the fence ceiling parameter."""

    state: PartState = Field(description="verified, refused (by the vehicle, then cleared), skipped (not uploaded), "
                             "mismatch (read back differently) or failed (the ceiling not confirmed).")
    reason: str | None = Field(None, description="Why it is not verified.")


class VehicleUpload(BaseModel):
    state: VehicleActivity | UploadState = Field(
        description="pending, connecting, uploading, verifying, then verified, failed, mismatch, refused, "
        "no-link or cancelled; 'idle' for a UAV with no tasks in the plan (nothing is uploaded to it)."
    )
    phase: str | None = Field(None, description="The transfer in progress, e.g. 'mission upload', 'fence verify'.")
    done: int | None = Field(None, description="Items done in the current phase.")
    total: int | None = Field(None, description="Items in the current phase.")
    items_sent: int = 0
    items_verified: int = 0
    items_total: int = 0
    error: str | None = None
    url: str | None = None
    attempts: int | None = Field(
        None, description="Transfers tried (a failed one is retried: uploads.attempts, GCS_UPLOADS__ATTEMPTS)."
    )
    parts: dict[str, PartOut] = Field(
        default_factory=dict,
        description="Once it ended, each part's result: 'mission', 'fence', 'rally' and the fence 'ceiling' "
        "parameter (as gcs upload reports them).",
    )
    notes: list[str] = Field(default_factory=list, description="What the operator should know (fence fitting, ...).")


class UploadAccepted(BaseModel):
    id: str
    status: UploadJobState
    status_url: str


class UploadStatus(BaseModel):
    id: str
    mission_id: str
    status: UploadJobState
    reason: str | None = None
    vehicles: dict[str, VehicleUpload]
    created_at: float
    finished_at: float | None = None

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"id": "9f1c0a8b7e6d4c3b2a1f0e9d8c7b6a59", "mission_id": "3e6b14a3897e4f33954c2084c320e413",
                 "status": "done", "reason": None, "created_at": 1797055400.0, "finished_at": 1797055403.2,
                 "vehicles": {"uav1": {"state": "verified", "items_sent": 42, "items_verified": 42,
                                       "items_total": 42, "error": None, "url": "udpout://127.0.0.1:14540"}}}
            ]
        }
    )


class UploadList(BaseModel):
    items: list[UploadStatus]


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: bool
    planner: bool
    queued: int
    planning: int
    version: str
