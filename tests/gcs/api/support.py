"""Shared pieces of the API tests: settings over a given database, a live uvicorn server, PostgreSQL."""

from __future__ import annotations

import os
import socket
import threading
import time
import warnings
from pathlib import Path

import pytest
import uvicorn

from gcs.api.server import header_deadline_protocol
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


def make_settings(tmp_path: Path, db: tuple[str, str | None], **kw: object) -> ServiceSettings:
    url, schema = db
    return ServiceSettings(database_url=url, database_schema=schema, path_db_dir=tmp_path / "pathdb", **kw)


class LiveServer:
    """The app served by uvicorn in a thread on 127.0.0.1 and a free port (for browsers and load tools)."""

    def __init__(self, app: object) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}"
        settings = getattr(getattr(getattr(app, "state", None), "services", None), "settings", None)
        timeout = settings.limits.header_timeout if settings is not None else 10.0
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",  # type: ignore[arg-type]
                                http=header_deadline_protocol(timeout))  # as `gcs serve` runs it
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(20)
