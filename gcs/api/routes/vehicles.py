"""/v1/vehicles: the links this deployment may open, each with its live state from its own messages."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, ConfigDict, Field, field_validator

from gcs.api.deps import ServicesDep
from gcs.api.errors import ApiError
from gcs.api.guards import BODY_RESPONSES
from gcs.api.routes.missions import _ERRORS, _stream_slot
from gcs.api.schemas import ErrorBody, ProblemOut
from gcs.api.streams import StreamSlot
from gcs.api.text import bad_character
from gcs.flights.service import FleetOps, fleet_ops
from gcs.jsontypes import JsonObject
from gcs.settings import ConfiguredVehicle

router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"])
OpsDep = Annotated[FleetOps, Depends(fleet_ops)]
VehicleName = Annotated[str, Path(min_length=1, max_length=64, description="The vehicle's name.")]


class VehicleOut(BaseModel):
    name: str
    url: str
    system_id: int
    source: Literal["settings", "registered"]
    autopilot: Literal["px4", "ardupilot"] | None = Field(description="Configured, else from its HEARTBEAT.")
    autopilot_source: Literal["configured", "heartbeat"] | None
    status: Literal["connected", "lost", "waiting", "closed"]
    link_error: str | None
    seconds_since_heartbeat: float | None
    state: JsonObject = Field(description="Live state from the vehicle's own messages (LiveState).")


class VehicleList(BaseModel):
    items: list[VehicleOut]


class VehicleRegistration(BaseModel):
    """POST /v1/vehicles: a vehicle made known to the service (its URL must be one the deployment allows)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"name": "copter-7", "url": "udpout://127.0.0.1:14540", "system_id": 1}]})

    name: str = Field(min_length=1, max_length=64)
    url: str = Field(description="udpin:// udpout:// tcpout:// HOST:PORT inside vehicle_networks (loopback by "
                                 "default), or an allowed serial:// device.")
    system_id: int = Field(1, ge=1, le=255)
    autopilot: Literal["px4", "ardupilot"] | None = Field(None, description="Default: the vehicle's HEARTBEAT.")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        why = bad_character(v)
        if why:
            raise ValueError(f"vehicle name {v!r}: {why}")
        return v

    @field_validator("url")
    @classmethod
    def _scheme(cls, v: str) -> str:
        scheme, sep, _ = v.partition("://")
        if not sep or scheme not in ("udpin", "udpout", "tcpout", "tcp", "serial"):
            raise ValueError("connection URL must start with udpin://, udpout://, tcpout://, tcp:// or serial://")
        return v


def _out(ops: FleetOps, name: str) -> VehicleOut:
    return VehicleOut.model_validate(ops.hub.describe(name))


@router.get("", response_model=VehicleList, summary="Configured and registered vehicles with their live state")
def list_vehicles(ops: OpsDep) -> VehicleList:
    return VehicleList(items=[_out(ops, n) for n in ops.hub.names()])


@router.post("", status_code=201, response_model=VehicleOut, summary="Register a vehicle (its link opens now)",
             responses={**BODY_RESPONSES, 409: {"model": ErrorBody, "description": "The name is taken."},
                        422: {"model": ErrorBody, "description": "A field is invalid or the URL not allowed."}})
def register_vehicle(body: VehicleRegistration, services: ServicesDep, ops: OpsDep) -> VehicleOut:
    existing = ops.hub.entry(body.name)
    if existing is not None:
        raise ApiError(409, "conflict", f"a vehicle named {body.name!r} exists already ({existing.source})")
    refusal = services.link_policy.check(body.url)
    if refusal is not None:
        raise ApiError(422, "invalid_vehicle", "the vehicle's link is not one this service may open",
                       [ProblemOut(path="url", kind=refusal.kind, message=refusal.message)])
    if ops.hub.by_url(body.url) is not None:
        raise ApiError(409, "conflict", f"{body.url} is already the link of vehicle {ops.hub.name_of_url(body.url)!r}")
    try:
        spec = ConfiguredVehicle(url=body.url, system_id=body.system_id, autopilot=body.autopilot)
    except ValueError as exc:
        raise ApiError(422, "invalid_vehicle", "the vehicle's URL does not parse",
                       [ProblemOut(path="url", kind="invalid", message=str(exc))]) from None
    ops.fstore.add_vehicle(body.name, spec.model_dump(mode="json"))
    ops.hub.register(body.name, spec)
    return _out(ops, body.name)


@router.get(
    "/events", response_class=EventSourceResponse, summary="Live vehicle states as server-sent events",
    responses={200: {"description": "'vehicles' events carrying a VehicleList, on every change (at most 4 a s).",
                     "content": {"text/event-stream": {"schema": {"type": "string"}}}},
               429: {"model": ErrorBody, "description": "This client has max_streams_per_client streams open."}},
)
async def vehicle_events(
    request: Request, ops: OpsDep, slot: Annotated[StreamSlot, Depends(_stream_slot)],
    max_seconds: Annotated[float, Query(gt=0, le=3600, description="End the stream after this long.")] = 900,
) -> AsyncIterator[ServerSentEvent]:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + max_seconds
    version = -1
    seq = 0
    try:
        while loop.time() < deadline and not await request.is_disconnected():
            if ops.hub.version != version:
                version = ops.hub.version
                seq += 1
                body = VehicleList(items=[_out(ops, n) for n in ops.hub.names()])
                yield ServerSentEvent(event="vehicles", id=str(seq), raw_data=body.model_dump_json())
            await asyncio.sleep(0.25)
    finally:
        slot.release()


@router.get("/{name}", response_model=VehicleOut, summary="One vehicle with its live state", responses=_ERRORS)
def get_vehicle(name: VehicleName, ops: OpsDep) -> VehicleOut:
    if ops.hub.entry(name) is None:
        raise ApiError(404, "not_found", f"no vehicle named {name!r} ({', '.join(ops.hub.names()) or 'none'})")
    return _out(ops, name)

