"""Property-based API testing from the OpenAPI schema (schemathesis): no 5xx, and every error is a JSON
ErrorBody that names the problem. The default run sends a few hundred requests; the slow one >= 1,000.

Driven through hypothesis directly (one test per operation) rather than schemathesis' pytest plugin,
whose lazy-fixture loader does not work with the pytest release pinned here.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from gcs.api.app import create_app
from gcs.settings import ServiceSettings
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import LiveServer, make_settings

SENT: dict[str, int] = {"default": 0, "slow": 0}


def _operations() -> list[Any]:
    doc = create_app(ServiceSettings(database_url="sqlite://")).openapi()  # the schema needs no database
    return [r.ok() for r in schemathesis.openapi.from_dict(doc).get_all_operations()]


OPERATIONS = _operations()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp: Path = tmp_path_factory.mktemp("schemathesis")
    app = create_app(make_settings(tmp, (f"sqlite:///{tmp / 'db.sqlite3'}", None), queue_limit=20),
                     plan_fn=quick_plan, upload_fn=quick_upload)
    live = LiveServer(app)
    yield live
    live.stop()


def _check(case: Any, base_url: str, run: str) -> None:
    # an event stream follows a (generated, valid) mission to its end: keep streams short
    params = {"max_seconds": 1} if case.path.endswith("/events") else None
    response = case.call(base_url=base_url, params=params, timeout=30)
    SENT[run] += 1
    case.validate_response(response, checks=[not_a_server_error])
    assert response.status_code < 500, response.text
    if response.status_code >= 400:
        content_type = response.headers.get("content-type", [""])
        assert str(content_type[0]).startswith("application/json"), response.headers
        body = json.loads(response.text)
        assert isinstance(body.get("error"), str) and body["error"], body
        assert isinstance(body.get("message"), str) and body["message"], body
        if response.status_code == 422:
            assert body.get("problems"), body  # which field, and why


def _run(op: Any, base_url: str, examples: int, run: str) -> None:
    @given(case=op.as_strategy())
    @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True,
              database=None)
    def each(case: Any) -> None:
        _check(case, base_url, run)

    each()


@pytest.mark.parametrize("op", OPERATIONS, ids=lambda op: op.label)
def test_api_contract(op: Any, server: LiveServer) -> None:
    _run(op, server.url, 10, "default")


@pytest.mark.slow
@pytest.mark.parametrize("op", OPERATIONS, ids=lambda op: op.label)
def test_api_contract_1000(op: Any, server: LiveServer) -> None:
    _run(op, server.url, 110, "slow")


@pytest.mark.slow
def test_at_least_1000_generated_requests() -> None:
    """Runs after the slow contract tests of this module (file order)."""
    print(f"schemathesis: {SENT['slow']} generated requests, no 5xx")
    assert SENT["slow"] >= 1000, SENT
