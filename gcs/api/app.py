"""The FastAPI app factory: ``create_app(settings)`` wires store, job runners, metrics and routes."""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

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
    store = Store(settings.database_url, settings.database_schema)
    metrics = ServiceMetrics(store)
    runner = PlanRunner(
        store, plan_fn, workers=settings.plan_workers, queue_limit=settings.queue_limit,
        path_db_dir=settings.path_db_dir, stage1_workers=settings.stage1_workers,
        resume_interrupted=settings.resume_interrupted, max_attempts=settings.max_attempts, observer=metrics,
        nice=settings.plan_nice, idle_class=settings.plan_idle_class, lease_seconds=settings.lease_seconds,
        heartbeat_seconds=settings.heartbeat_seconds, dask_scheduler=settings.dask_scheduler,
    )
    shutdown = threading.Event()
    vehicles = VehicleHub(settings.vehicles, settings.signing_keys, settings.flights.lost_after)
    upload_runner = UploadRunner(
        store, vehicles.releasing(upload_fn or default_upload_function(
            settings.upload_timeout, shutdown, settings.upload_attempts, settings.upload_home_limit)),
        workers=settings.upload_workers, observer=metrics, cancel=shutdown, lease_seconds=settings.lease_seconds,
        heartbeat_seconds=settings.heartbeat_seconds, owner=runner.owner,
    )
    limits = Limits(
        max_tasks=settings.max_tasks, max_uavs=settings.max_uavs, max_obstacles=settings.max_obstacles,
        max_mesh_faces=settings.max_mesh_faces, max_request_bytes=settings.max_body_bytes,
    )
    fleet = FleetOps(vehicles, FlightStore(store), FlightRunner(
        FlightStore(store), vehicles, settings.flights, runner.owner, settings.lease_seconds,
        settings.heartbeat_seconds), settings.flights)
    services = Services(settings, store, runner, upload_runner, metrics, limits, vehicles,
                        LinkPolicy.from_settings(settings, vehicles),
                        StatusFeed(lambda mission_ids: missions.snapshots(services, mission_ids)),
                        StreamSlots(settings.max_streams_per_client))

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        store.migrate()
        resumed, failed = runner.start()
        if resumed or failed:
            log.warning("after restart: %d interrupted plans resumed, %d marked failed", resumed, failed)
        if flown := fleet.start():
            log.warning("after restart: monitoring of %d flights resumed", flown)
        try:
            yield
        finally:
            fleet.stop()
            services.feed.close()
            runner.stop()
            upload_runner.stop()
            store.close()

    app = FastAPI(
        title="UAV mission planner",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
    )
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
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "Idempotency-Key"],
        )
    # outermost last: timing sees every answer; origin before content type before the body is read
    app.add_middleware(guards.BodyLimit, limit=settings.max_body_bytes)
    app.add_middleware(guards.BodyDeadline, timeout=settings.body_timeout)
    app.add_middleware(guards.JsonOnly)
    app.add_middleware(guards.SameOrigin, settings=settings)
    app.add_middleware(guards.Observed, metrics=metrics)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _openapi(app: FastAPI) -> dict[str, Any]:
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
