"""/healthz (liveness + readiness in one) and /metrics (Prometheus text format)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, Depends, Response
from prometheus_client import CONTENT_TYPE_LATEST

from gcs.api.deps import ServicesDep, require_api_key
from gcs.api.schemas import Health

router = APIRouter(tags=["operations"])


def _version() -> str:
    try:
        return version("uav-mission-planner")
    except PackageNotFoundError:
        return "0+unknown"


@router.get("/healthz", response_model=Health, summary="Is the service up (database reachable, planner running)?")
def healthz(services: ServicesDep, response: Response) -> Health:
    try:
        db = services.store.ping()
        counts = services.store.jobs_by_state()
    except Exception:
        db, counts = False, {}
    planner = services.runner.accepting
    ok = db and planner
    if not ok:
        response.status_code = 503
    return Health(
        status="ok" if ok else "degraded", database=db, planner=planner, queued=counts.get("queued", 0),
        planning=counts.get("planning", 0), version=_version(),
    )


@router.get(
    "/metrics",
    summary="Prometheus metrics: jobs by state, stage durations, upload results",
    response_class=Response,
    dependencies=[Depends(require_api_key)],
    responses={200: {"content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}}}},
)
def metrics(services: ServicesDep) -> Response:
    return Response(services.metrics.render(), media_type=CONTENT_TYPE_LATEST)
