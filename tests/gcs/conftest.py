"""Fixtures shared by the gcs tests: a migrated store on SQLite and on PostgreSQL."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.store import Store
from tests.gcs.api.support import drop_schema, postgres_or_skip


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Store]:
    """A migrated store; on PostgreSQL in a schema of its own, so parallel runs never collide."""
    if request.param == "sqlite":
        s = Store(f"sqlite:///{tmp_path / 'gcs.sqlite3'}")
        s.migrate()
        yield s
        s.close()
        return
    url = postgres_or_skip()
    schema = f"t_{uuid.uuid4().hex[:12]}"
    s = Store(url, schema)
    s.migrate()
    yield s
    s.close()
    drop_schema(url, schema)
