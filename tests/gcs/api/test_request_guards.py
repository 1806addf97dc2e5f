"""Cross-site submissions: JSON endpoints take only application/json (415), and a state-changing request
from a browser origin other than the service's own is refused (403), on loopback too."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from tests.gcs.api.helpers import demo_mission, wait_for
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import make_settings

OWN = "http://127.0.0.1:8000"  # the TestClient's base URL below: the service's own origin


@pytest.fixture
def own(tmp_path: Path) -> Iterator[TestClient]:
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None))
    with TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload), base_url=OWN) as c:
        yield c


@pytest.mark.parametrize("content_type", [
    "text/plain", "text/plain;charset=UTF-8", "application/x-www-form-urlencoded",
    "multipart/form-data; boundary=x", None, "application/json-patch+json", "application/json; charset=latin-1",
])
def test_json_endpoints_refuse_other_content_types(own: TestClient, content_type: str | None) -> None:
    headers = {"content-type": content_type} if content_type else {}
    r = own.post("/v1/missions", content=json.dumps(demo_mission()), headers=headers)
    assert r.status_code == 415, r.text
    assert r.json()["error"] == "unsupported_media_type" and "application/json" in r.json()["message"]
    mid = "0" * 32
    r = own.post(f"/v1/missions/{mid}/uploads", content=b'{"vehicles": {}}', headers=headers)
    assert r.status_code == 415, r.text
    assert own.get("/v1/missions").json()["total"] == 0


def test_json_with_or_without_utf8_charset_is_accepted(own: TestClient) -> None:
    for ct in ("application/json", "application/json; charset=utf-8", "Application/JSON;charset=\"UTF-8\""):
        r = own.post("/v1/missions", content=json.dumps(demo_mission(seed=len(ct))), headers={"content-type": ct})
        assert r.status_code == 202, (ct, r.text)


def test_415_is_documented(own: TestClient) -> None:
    doc = own.get("/openapi.json").json()
    assert "415" in doc["paths"]["/v1/missions"]["post"]["responses"]
    assert "415" in doc["paths"]["/v1/missions/{mission_id}/uploads"]["post"]["responses"]
    assert "403" in doc["paths"]["/v1/missions/{mission_id}"]["delete"]["responses"]


@pytest.mark.parametrize("headers", [
    {"Origin": "https://evil.example"},
    {"Origin": "null"},
    {"Origin": "http://127.0.0.1:9999"},  # another port on loopback is another origin
    {"Origin": "http://localhost.evil.example:8000"},
    {"Sec-Fetch-Site": "cross-site"},
    {"Sec-Fetch-Site": "same-site"},
    {"Origin": OWN, "Sec-Fetch-Site": "cross-site"},
])
def test_state_changes_from_other_origins_are_refused_on_loopback(own: TestClient, headers: dict[str, str]) -> None:
    r = own.post("/v1/missions", json=demo_mission(), headers=headers)
    assert r.status_code == 403, r.text
    assert r.json()["error"] == "cross_origin" and "origin" in r.json()["message"]
    assert own.delete(f"/v1/missions/{'0' * 32}", headers=headers).status_code == 403
    assert own.get("/v1/missions", headers=headers).status_code == 200  # reads: CORS keeps the answer from the page
    assert own.get("/v1/missions").json()["total"] == 0


def test_the_services_own_pages_and_plain_clients_may_submit(own: TestClient) -> None:
    for headers in ({}, {"Origin": OWN}, {"Origin": OWN, "Sec-Fetch-Site": "same-origin"},
                    {"Sec-Fetch-Site": "none"}, {"Sec-Fetch-Site": "same-origin"}):
        r = own.post("/v1/missions", json=demo_mission(seed=1 + len(headers) + len(str(headers))), headers=headers)
        assert r.status_code == 202, (headers, r.text)
    mid = r.json()["id"]
    wait_for(own, mid, ("done",))
    assert own.delete(f"/v1/missions/{mid}", headers={"Origin": OWN}).status_code == 409  # past the guard


def test_dns_rebinding_host_is_not_the_services_origin(tmp_path: Path) -> None:
    """A page on evil.example rebound to 127.0.0.1 sends Host and Origin evil.example: not ours."""
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None))
    app = create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)
    with TestClient(app, base_url="http://evil.example:8000") as c:
        r = c.post("/v1/missions", json=demo_mission(), headers={"Origin": "http://evil.example:8000"})
        assert r.status_code == 403, r.text


def test_configured_cors_origins_may_submit(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None),
                             cors_origins=["https://ops.example"])
    with TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload), base_url=OWN) as c:
        r = c.post("/v1/missions", json=demo_mission(), headers={"Origin": "https://ops.example",
                                                                 "Sec-Fetch-Site": "cross-site"})
        assert r.status_code == 202, r.text
        assert r.headers["access-control-allow-origin"] == "https://ops.example"
        evil = c.post("/v1/missions", json=demo_mission(), headers={"Origin": "https://evil.example"})
        assert evil.status_code == 403
