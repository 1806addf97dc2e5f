"""Fixtures of the API tests: a service on SQLite or PostgreSQL with the stand-in planner."""

from __future__ import annotations

import os
import sys
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

sys.path.insert(0, str(Path(__file__).parent))  # standin / helpers, also for the planning processes
from standin import quick_plan, quick_upload

from gcs.api.app import create_app
from gcs.settings import ServiceSettings

PG_URL = os.environ.get("DATABASE_URL_TEST", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def postgres_or_skip() -> str:
    """The test PostgreSQL URL, or a loud skip where no server answers."""
    import psycopg

    try:
        psycopg.connect(PG_URL.replace("+psycopg", ""), connect_timeout=2).close()
    except Exception as exc:
        msg = f"PostgreSQL NOT REACHABLE at {PG_URL} ({type(exc).__name__}): PostgreSQL store tests SKIPPED"
        warnings.warn(msg, pytest.PytestWarning, stacklevel=2)
        pytest.skip(msg)
    return PG_URL


def drop_schema(url: str, schema: str) -> None:
    import psycopg

    with psycopg.connect(url.replace("+psycopg", ""), autocommit=True) as conn:
        conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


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


def make_settings(tmp_path: Path, db: tuple[str, str | None], **kw: object) -> ServiceSettings:
    url, schema = db
    return ServiceSettings(database_url=url, database_schema=schema, path_db_dir=tmp_path / "pathdb", **kw)


@pytest.fixture
def settings(tmp_path: Path) -> ServiceSettings:
    return make_settings(tmp_path, (f"sqlite:///{tmp_path / 'gcs.sqlite3'}", None))


@pytest.fixture
def client(settings: ServiceSettings) -> Iterator[TestClient]:
    app = create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)
    with TestClient(app) as c:
        yield c


class LiveServer:
    """The app served by uvicorn in a thread on 127.0.0.1 and a free port (for browsers and load tools)."""

    def __init__(self, app: object) -> None:
        import socket
        import threading

        import uvicorn

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning")  # type: ignore[arg-type]
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        import time

        deadline = time.monotonic() + 30
        while not self.server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(20)


@pytest.fixture
def live_server(settings: ServiceSettings) -> Iterator[LiveServer]:
    server = LiveServer(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload))
    yield server
    server.stop()
