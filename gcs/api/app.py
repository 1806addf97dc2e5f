"""The FastAPI app factory: ``create_app(settings)`` wires store, job runners, metrics and routes."""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi

from gcs.api import errors, guards
from gcs.api.deps import Services, require_api_key
from gcs.api.links import LinkPolicy
from gcs.api.metrics import ServiceMetrics
from gcs.api.routes import flights, health, missions, uploads, viewer
from gcs.api.routes import vehicles as vehicle_routes
from gcs.api.streams import StatusFeed, StreamSlots
from gcs.flights.runner import FlightRunner
from gcs.flights.service import FleetOps
from gcs.flights.store import FlightStore
from gcs.jobs import PlanFunction, PlanRunner, UploadFunction, UploadRunner, default_upload_function
from gcs.jsontypes import JsonObject
from gcs.settings import ServiceSettings
from gcs.store import Store
from gcs.vehicles.hub import VehicleHub
from planner.model import Mission
from planner.validation import Limits

log = logging.getLogger("gcs.api")

DESCRIPTION = """\
Multi-UAV mission planning as a service: POST a mission, follow its planning progress (stages 1-3 of
the method), fetch or export the plan, view it in 3D, and upload it to the vehicles with verification.
Every error is a JSON `ErrorBody` naming each problem by JSON path.
"""


def create_app(
    settings: ServiceSettings | None = None,
    *,
    plan_fn: PlanFunction | None = None,
    upload_fn: UploadFunction | None = None,
) -> FastAPI:
    """The service as an ASGI app; ``plan_fn`` / ``upload_fn`` replace the real ones only in tests."""
    settings = settings or ServiceSettings()
    settings.check_exposure()
    services = _services(settings, plan_fn, upload_fn)
    fleet = _fleet_ops(settings, services)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        services.store.migrate()
        resumed, failed = services.runner.start()
        if resumed or failed:
            log.warning("after restart: %d interrupted plans resumed, %d marked failed", resumed, failed)
        if flown := fleet.start():
            log.warning("after restart: monitoring of %d flights resumed", flown)
        try:
            yield
        finally:
            fleet.stop()
            services.feed.close()
            services.runner.stop()
            services.uploads.stop()
            services.store.close()

    app = FastAPI(title="UAV mission planner", version="1", description=DESCRIPTION, lifespan=lifespan)
    app.state.services = services
    app.state.fleet_ops = fleet
    errors.install(app)
    auth = [Depends(require_api_key)]
    app.include_router(missions.router, dependencies=auth)
    app.include_router(uploads.router, dependencies=auth)
    app.include_router(vehicle_routes.router, dependencies=auth)
    app.include_router(flights.router, dependencies=auth)
    app.include_router(health.router)
    app.include_router(viewer.router)
    app.include_router(viewer.data_router, dependencies=auth)
    _add_guards(app, settings, services.metrics)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _services(settings: ServiceSettings, plan_fn: PlanFunction | None,
              upload_fn: UploadFunction | None) -> Services:
    """The store, the job runners (each given its settings section) and what the routes share."""
    store = Store(settings.database_url, settings.database_schema)
    metrics = ServiceMetrics(store)
    planning, sending, caps, replicas = settings.planning, settings.uploads, settings.limits, settings.replicas
    runner = PlanRunner(
        store, plan_fn, workers=planning.workers, queue_limit=planning.queue_limit,
        path_db_dir=planning.path_db_dir, stage1_workers=planning.stage1_workers,
        resume_interrupted=planning.resume_interrupted, max_attempts=planning.max_attempts, observer=metrics,
        nice=planning.nice, idle_class=planning.idle_class, lease_seconds=replicas.lease_seconds,
        heartbeat_seconds=replicas.heartbeat_seconds, dask_scheduler=planning.dask_scheduler,
        planner_settings=planning.planner,
    )
    shutdown = threading.Event()
    vehicles = VehicleHub(settings.vehicles, settings.security.signing_keys, settings.flights.lost_after)
    upload_runner = UploadRunner(  # an upload closes the vehicle's shared link while it talks to the vehicle itself
        store, vehicles.releasing(
            upload_fn or default_upload_function(sending.timeout, shutdown, sending.attempts, sending.home_limit)),
        workers=sending.workers, observer=metrics, cancel=shutdown, lease_seconds=replicas.lease_seconds,
        heartbeat_seconds=replicas.heartbeat_seconds, owner=runner.owner,
    )
    limits = Limits(
        max_tasks=caps.max_tasks, max_uavs=caps.max_uavs, max_obstacles=caps.max_obstacles,
        max_mesh_faces=caps.max_mesh_faces, max_request_bytes=caps.max_body_bytes,
    )
    services = Services(settings, store, runner, upload_runner, metrics, limits, vehicles,
                        LinkPolicy.from_settings(settings, vehicles),
                        StatusFeed(lambda mission_ids: missions.snapshots(services, mission_ids)),
                        StreamSlots(caps.max_streams_per_client))
    return services


def _fleet_ops(settings: ServiceSettings, services: Services) -> FleetOps:
    """Flight operations over the service's shared vehicle links, each flight held under a replica lease."""
    hub = services.vehicles
    assert isinstance(hub, VehicleHub)
    replicas = settings.replicas
    runner = FlightRunner(FlightStore(services.store), hub, settings.flights, services.runner.owner,
                          replicas.lease_seconds, replicas.heartbeat_seconds)
    return FleetOps(hub, FlightStore(services.store), runner, settings.flights)


def _add_guards(app: FastAPI, settings: ServiceSettings, metrics: ServiceMetrics) -> None:
    """CORS when configured, then the request guards (outermost last: timing sees every answer; origin
    before content type before the body is read)."""
    if settings.security.cors_origins:
        app.add_middleware(
            CORSMiddleware, allow_origins=settings.security.cors_origins, allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "Idempotency-Key"],
        )
    app.add_middleware(guards.BodyLimit, limit=settings.limits.max_body_bytes)
    app.add_middleware(guards.BodyDeadline, timeout=settings.limits.body_timeout)
    app.add_middleware(guards.JsonOnly)
    app.add_middleware(guards.SameOrigin, settings=settings)
    app.add_middleware(guards.Observed, metrics=metrics)


def _openapi(app: FastAPI) -> JsonObject:
    """The generated schema plus the Mission body of POST /v1/missions, with the demo mission as example."""
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    mission_schema = Mission.model_json_schema(by_alias=True, ref_template="#/components/schemas/{model}")
    for name, sub in mission_schema.pop("$defs", {}).items():
        components.setdefault(name, sub)
    try:
        mission_schema["examples"] = [missions._mission_example()]
    except Exception:  # the example is documentation only
        log.debug("no demo mission example", exc_info=True)
    components["Mission"] = mission_schema
    app.openapi_schema = schema
    return schema
