"""Property-based API testing from the OpenAPI schema (schemathesis): no 5xx, no status the schema does not
document, and every error is a JSON ErrorBody that names the problem. The default run is a short
deterministic pass (derandomized, 10 cases per operation); the slow one sends >= 3,000 requests with a
seed that changes per run (printed; ``SCHEMATHESIS_SEED=N`` repeats a run).

Driven through hypothesis directly (one test per operation) rather than schemathesis' pytest plugin,
whose lazy-fixture loader does not work with the pytest release pinned here.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, seed, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import status_code_conformance

from gcs.api.app import create_app
from gcs.settings import ServiceSettings
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import LiveServer, make_settings

SENT: dict[str, int] = {"default": 0, "slow": 0}
SLOW_SEED = int(os.environ.get("SCHEMATHESIS_SEED") or random.SystemRandom().randrange(2**32))
SLOW_TARGET = 3000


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
    case.validate_response(response, checks=[not_a_server_error, status_code_conformance])
    assert response.status_code < 500, response.text
    if response.status_code >= 400:
        content_type = response.headers.get("content-type", [""])
        assert str(content_type[0]).startswith("application/json"), response.headers
        body = json.loads(response.text)
        assert isinstance(body.get("error"), str) and body["error"], body
        assert isinstance(body.get("message"), str) and body["message"], body
        if response.status_code == 422:
            assert body.get("problems"), body  # which field, and why


def _run(op: Any, base_url: str, examples: int, run: str, run_seed: int | None = None) -> None:
    @given(case=op.as_strategy())
    @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck),
              derandomize=run_seed is None, database=None)
    def each(case: Any) -> None:
        _check(case, base_url, run)

    (each if run_seed is None else seed(run_seed)(each))()


@pytest.mark.parametrize("op", OPERATIONS, ids=lambda op: op.label)
def test_api_contract(op: Any, server: LiveServer) -> None:
    _run(op, server.url, 10, "default")


@pytest.fixture(scope="module")
def slow_seed(request: pytest.FixtureRequest) -> int:
    """The slow run's seed, printed at once (visible without -s; a failure's report repeats it)."""
    line = f"schemathesis slow run: seed {SLOW_SEED} (repeat with SCHEMATHESIS_SEED={SLOW_SEED})"
    capture = request.config.pluginmanager.getplugin("capturemanager")
    if capture is not None:
        with capture.global_and_fixture_disabled():
            print(f"\n{line}", flush=True)
    else:
        print(line)
    return SLOW_SEED


@pytest.mark.slow
@pytest.mark.parametrize("op", OPERATIONS, ids=lambda op: op.label)
def test_api_contract_3000(op: Any, server: LiveServer, slow_seed: int) -> None:
    """Operations without parameters have one case; the others share the 3,000 (and some more)."""
    with_params = sum(1 for o in OPERATIONS if o.path_parameters or o.query or o.body)
    _run(op, server.url, 1 + (SLOW_TARGET * 6 // 5) // with_params, "slow", run_seed=slow_seed + OPERATIONS.index(op))


@pytest.mark.slow
def test_at_least_3000_generated_requests(slow_seed: int, request: pytest.FixtureRequest) -> None:
    """Runs after the slow contract tests of this module (file order)."""
    line = f"schemathesis: {SENT['slow']} generated requests with seed {slow_seed}, no 5xx, no undocumented status"
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled() if capture is not None else contextlib.nullcontext():
        print(f"\n{line}", flush=True)
    assert SENT["slow"] >= SLOW_TARGET, SENT
