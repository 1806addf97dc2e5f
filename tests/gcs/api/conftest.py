"""Fixtures of the API tests: a service on SQLite or PostgreSQL with the stand-in planner."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.settings import ServiceSettings
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import LiveServer, drop_schema, make_settings, postgres_or_skip


@pytest.fixture(params=["sqlite", "postgres"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[str, str | None]]:
    """(database_url, schema): a fresh SQLite file, or a fresh PostgreSQL schema dropped afterwards."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'gcs.sqlite3'}", None
        return
    url = postgres_or_skip()
    schema = f"t_{uuid.uuid4().hex[:12]}"
    yield url, schema
    drop_schema(url, schema)


@pytest.fixture
def settings(tmp_path: Path) -> ServiceSettings:
    return make_settings(tmp_path, (f"sqlite:///{tmp_path / 'gcs.sqlite3'}", None))


@pytest.fixture
def client(settings: ServiceSettings) -> Iterator[TestClient]:
    app = create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)
    with TestClient(app) as c:
        yield c


@pytest.fixture
def live_server(settings: ServiceSettings) -> Iterator[LiveServer]:
    server = LiveServer(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload))
    yield server
    server.stop()
