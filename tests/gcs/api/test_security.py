"""API keys (hashed at rest, Bearer), exposure rule, body size limit, closed CORS, no paths from requests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.settings import ServiceSettings, hash_api_key
from tests.gcs.api.helpers import demo_mission
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import make_settings


def _sqlite(tmp_path: Path) -> tuple[str, None]:
    return f"sqlite:///{tmp_path / 'db.sqlite3'}", None


def test_bearer_key_required_when_keys_configured(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, _sqlite(tmp_path), api_key_hashes=[hash_api_key("s3cret-key")])
    assert "s3cret-key" not in settings.model_dump_json()  # only the hash is held
    with TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)) as c:
        r = c.get("/v1/missions")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert r.json()["error"] == "unauthorized"
        assert c.get("/v1/missions", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/v1/missions", headers={"Authorization": "Basic czNjcmV0LWtleQ=="}).status_code == 401
        ok = {"Authorization": "Bearer s3cret-key"}
        assert c.get("/v1/missions", headers=ok).status_code == 200
        assert c.post("/v1/missions", json=demo_mission()).status_code == 401
        assert c.post("/v1/missions", json=demo_mission(), headers=ok).status_code == 202
        assert c.get("/metrics").status_code == 401 and c.get("/metrics", headers=ok).status_code == 200
        assert c.get("/healthz").status_code == 200  # probes need no key


def test_non_loopback_bind_needs_keys(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not loopback"):
        create_app(make_settings(tmp_path, _sqlite(tmp_path), host="0.0.0.0"))
    create_app(make_settings(tmp_path, _sqlite(tmp_path), host="0.0.0.0", api_key_hashes=[hash_api_key("k")]))
    with pytest.raises(ValueError, match="hashed"):
        ServiceSettings(api_key_hashes=["plain-text-key"])


def test_body_size_limit(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, _sqlite(tmp_path), max_body_bytes=4096)
    with TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)) as c:
        big = demo_mission()
        big["name"] = "x" * 150
        big["tasks"] = big["tasks"] * 20
        r = c.post("/v1/missions", json=big)
        assert r.status_code == 413, r.text
        assert r.json()["error"] == "too_large" and "limit is 4096" in r.json()["message"]

        def chunks() -> Iterator[bytes]:  # no Content-Length: cut while reading
            yield from (b" " * 1000 for _ in range(10))

        r = c.post("/v1/missions", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413 and r.json()["error"], r.text


def test_cors_closed_by_default_and_open_when_configured(tmp_path: Path) -> None:
    pre = {"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"}
    with TestClient(create_app(make_settings(tmp_path, _sqlite(tmp_path)), plan_fn=quick_plan)) as c:
        r = c.options("/v1/missions", headers=pre)
        assert "access-control-allow-origin" not in r.headers
        assert "access-control-allow-origin" not in c.get("/v1/missions", headers={"Origin": "https://x"}).headers
    settings = make_settings(tmp_path, _sqlite(tmp_path), cors_origins=["https://ops.example"])
    with TestClient(create_app(settings, plan_fn=quick_plan)) as c:
        r = c.options("/v1/missions", headers={**pre, "Origin": "https://ops.example"})
        assert r.headers["access-control-allow-origin"] == "https://ops.example"


def test_mission_size_limits_come_from_the_validator(client: TestClient, tmp_path: Path) -> None:
    big = demo_mission()
    big["tasks"] = [{**big["tasks"][0], "id": f"t{i}"} for i in range(2001)]
    r = client.post("/v1/missions", json=big)
    assert r.status_code == 422
    assert any(p["path"] == "tasks" for p in r.json()["problems"]), r.json()
    settings = make_settings(tmp_path, _sqlite(tmp_path), max_tasks=4, max_uavs=2)
    with TestClient(create_app(settings, plan_fn=quick_plan)) as c:
        r = c.post("/v1/missions", json=demo_mission())  # 8 tasks, 3 UAVs
        assert r.status_code == 422
        assert {p["path"] for p in r.json()["problems"]} >= {"tasks", "fleet"}, r.json()
