"""The 3D plan viewer: an HTML page, its script and plotly.js (from the plotly wheel), and the figure data."""

from __future__ import annotations

from functools import cache
from importlib import resources
from pathlib import Path
from typing import Literal

from fastapi import APIRouter, Response
from fastapi.responses import HTMLResponse

from gcs.api.deps import ServicesDep
from gcs.api.errors import ApiError
from gcs.api.figure import figures_json
from gcs.api.routes.flights import FlightId
from gcs.api.routes.missions import _ERRORS, MissionId, _plan_text
from planner.model import Mission, Plan

router = APIRouter(tags=["viewer"], include_in_schema=False)
data_router = APIRouter(tags=["viewer"])

_STATIC = Path(__file__).resolve().parent.parent / "static"
_CACHE = {"Cache-Control": "public, max-age=86400"}
_CSP = (
    "default-src 'none'; script-src 'self' 'unsafe-eval'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; connect-src 'self'; worker-src blob:"
)


@cache
def _plotly_js() -> bytes:
    """plotly.min.js as shipped inside the plotly wheel: nothing is fetched from the internet."""
    return resources.files("plotly").joinpath("package_data/plotly.min.js").read_bytes()


@router.get("/missions/{mission_id}/view", response_class=HTMLResponse)
def view(mission_id: MissionId) -> HTMLResponse:
    """The page itself holds no mission data; its script fetches the figures (with the API key)."""
    page = (_STATIC / "viewer.html").read_text().replace("{{MISSION_ID}}", mission_id)
    return HTMLResponse(page, headers={"Content-Security-Policy": _CSP})


@router.get("/missions/{mission_id}/flights/{flight_id}/view", response_class=HTMLResponse)
def flight_view(mission_id: MissionId, flight_id: FlightId) -> HTMLResponse:
    """The live flight monitor; like the plan viewer, its script fetches everything (with the API key)."""
    page = (_STATIC / "flight.html").read_text().replace("{{MISSION_ID}}", mission_id)
    return HTMLResponse(page.replace("{{FLIGHT_ID}}", flight_id), headers={"Content-Security-Policy": _CSP})


@router.get("/static/plotly.min.js")
def plotly_js() -> Response:
    return Response(_plotly_js(), media_type="text/javascript", headers=_CACHE)


@router.get("/static/{name}.js")
def viewer_js(name: Literal["viewer", "flight"]) -> Response:
    return Response((_STATIC / f"{name}.js").read_bytes(), media_type="text/javascript")


@data_router.get(
    "/v1/missions/{mission_id}/figure",
    summary="The viewer's figures (plotly JSON): 3D scene with time slider, and the Gantt timeline",
    responses={**_ERRORS, 409: {"description": "Not planned (yet).", "model": None}},
)
def figure(mission_id: MissionId, services: ServicesDep) -> Response:
    plan = Plan.model_validate_json(_plan_text(services, mission_id))
    rec = services.store.get_mission(mission_id)
    if rec is None:
        raise ApiError(404, "not_found", f"no mission with id {mission_id!r}")
    return Response(figures_json(plan, Mission.model_validate_json(rec.body)), media_type="application/json")
