"""Exports: the download's file name per RFC 6266 / 5987, for any mission name and UAV id."""

from __future__ import annotations

import email.message
import email.utils
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.api.app import create_app
from gcs.api.text import bad_character
from tests.gcs.api.helpers import demo_mission, wait_for
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import make_settings

EXTENSIONS = {"qgc-plan": "plan", "wpl": "waypoints", "geojson": "geojson", "csv": "csv"}


def _params(header: str) -> list[tuple[str, Any]]:
    msg = email.message.Message()
    msg["Content-Disposition"] = header
    return [(k, v) for k, v in msg.get_params(header="content-disposition") or [] if k == "filename"]


def parsed_filename(header: str) -> str:
    """The file name an RFC 6266 reader takes: ``filename*`` (RFC 5987, decoded by the stdlib's RFC 2231
    code) where present."""
    extended = [v for _, v in _params(header) if isinstance(v, tuple)]
    assert len(extended) == 1 and extended[0][0] == "UTF-8", header
    return str(email.utils.collapse_rfc2231_value(extended[0]))


def ascii_fallback(header: str) -> str:
    plain = [v for _, v in _params(header) if isinstance(v, str)]
    assert len(plain) == 1, header
    return str(plain[0])


def expected_name(stem: str, ext: str) -> str:
    stem = stem.replace("/", "_").replace("\\", "_")[:120]
    return f"{stem if stem.strip() else 'mission'}.{ext}"


@pytest.fixture(scope="module")
def module_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    tmp: Path = tmp_path_factory.mktemp("export")
    app = create_app(make_settings(tmp, (f"sqlite:///{tmp / 'db.sqlite3'}", None), plan_workers=2),
                     plan_fn=quick_plan, upload_fn=quick_upload)
    with TestClient(app) as c:
        yield c


def _planned(client: TestClient, name: str, uavs: list[str]) -> tuple[int, dict[str, Any]]:
    body = demo_mission(name)
    body["fleet"] = [{**body["fleet"][i % len(body["fleet"])], "id": u} for i, u in enumerate(uavs)]
    r = client.post("/v1/missions", json=body)
    if r.status_code != 202:
        return r.status_code, r.json()
    return 202, wait_for(client, r.json()["id"], ("done",))


def _check_exports(client: TestClient, mission_id: str, name: str, uavs: list[str]) -> None:
    for fmt, ext in EXTENSIONS.items():
        for uav in ([*uavs] if fmt in ("qgc-plan", "wpl") else [None, uavs[0]]):
            r = client.get(f"/v1/missions/{mission_id}/export", params={"format": fmt, **({"uav": uav} if uav else {})})
            assert r.status_code == 200, (fmt, uav, r.text)
            header = r.headers["content-disposition"]
            stem = f"{name}-{uav}" if fmt in ("qgc-plan", "wpl") else name
            assert parsed_filename(header) == expected_name(stem, ext), header
            fallback = ascii_fallback(header)
            assert fallback.isascii() and fallback.endswith(f".{ext}") and "/" not in fallback, header


def test_non_latin1_names_and_uav_ids_export(module_client: TestClient) -> None:
    """The issue's 500s: a UAV id Ω in the query, and a mission name outside Latin-1."""
    status, done = _planned(module_client, "Ωμέγα 任务 ✈", ["Ω", "uav-2"])
    assert status == 202, done
    _check_exports(module_client, done["id"], "Ωμέγα 任务 ✈", ["Ω", "uav-2"])
    r = module_client.get(f"/v1/missions/{done['id']}/export", params={"format": "geojson", "uav": "no-such-Ω"})
    assert r.status_code == 422 and r.json()["problems"][0]["path"] == "query:uav", r.text


names = st.text(max_size=200)
ids = st.text(min_size=1, max_size=64)


@given(name=names, uavs=st.lists(ids, min_size=1, max_size=3, unique=True))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
def test_any_unicode_name_and_uav_id_exports_or_is_refused_by_path(
    module_client: TestClient, name: str, uavs: list[str]
) -> None:
    status, body = _planned(module_client, name, uavs)
    bad = {"name": bad_character(name), **{f"fleet[{i}].id": bad_character(u) for i, u in enumerate(uavs)}}
    bad = {path: why for path, why in bad.items() if why}
    if bad:
        assert status == 422, body
        assert {p["path"] for p in body["problems"] if p["kind"] == "bad_character"} == set(bad), body
        return
    if status != 202:  # the validator's own rules (e.g. an id made of spaces) may refuse it: by path, no 500
        assert status == 422 and body["problems"], body
        return
    _check_exports(module_client, body["id"], name, uavs)
