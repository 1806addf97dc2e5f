"""Dependencies injected into routes: the app's services and the API-key check."""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from gcs.api.errors import ApiError
from gcs.api.links import LinkPolicy, VehicleRegistry
from gcs.api.metrics import ServiceMetrics
from gcs.api.streams import StatusFeed, StreamSlots
from gcs.jobs import PlanRunner, UploadRunner
from gcs.settings import ServiceSettings, hash_api_key
from gcs.store import Store
from planner.validation import Limits


@dataclass
class Services:
    """Everything a route may use; built once by ``create_app`` and kept on ``app.state``."""

    settings: ServiceSettings
    store: Store
    runner: PlanRunner
    uploads: UploadRunner
    metrics: ServiceMetrics
    limits: Limits
    vehicles: VehicleRegistry
    link_policy: LinkPolicy
    feed: StatusFeed
    streams: StreamSlots


def get_services(request: Request) -> Services:
    services: Services = request.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(get_services)]

_bearer = HTTPBearer(auto_error=False, description="An API key issued by the operator.")


def require_api_key(
    services: ServicesDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Checks ``Authorization: Bearer <key>`` against the hashed keys, when any are configured."""
    hashes = services.settings.security.api_key_hashes
    if not hashes:
        return
    challenge = {"WWW-Authenticate": "Bearer"}
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise ApiError(401, "unauthorized", "this service needs 'Authorization: Bearer <API key>'", headers=challenge)
    offered = hash_api_key(credentials.credentials)
    if not any(hmac.compare_digest(offered, h) for h in hashes):
        raise ApiError(401, "unauthorized", "the API key is not valid", headers=challenge)
