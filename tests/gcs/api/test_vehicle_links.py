"""Which vehicle links the service may open is the deployment's decision: configured vehicles, or URLs in
the configured networks (loopback by default); anything else is refused at validation by JSON path."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from gcs.api.app import create_app
from gcs.mavlink.transport import parse_url
from gcs.settings import ServiceSettings
from tests.gcs.api.helpers import demo_mission, wait_for
from tests.gcs.api.standin import quick_plan
from tests.gcs.api.support import make_settings

UAVS = [u["id"] for u in demo_mission()["fleet"]]
SENT: list[dict[str, Any]] = []


def recording_upload(plan: Any, mission: Any, vehicles: Any, on_vehicle: Any) -> dict[str, dict[str, Any]]:
    """Records what the service would connect to; opens nothing."""
    SENT.append({u: dataclasses.asdict(v) for u, v in vehicles.items()})
    return {u: {"state": "verified", "items_sent": 1, "items_verified": 1, "items_total": 1, "url": v.url}
            for u, v in vehicles.items()}


def _client(tmp_path: Path, **kw: Any) -> TestClient:
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None), **kw)
    return TestClient(create_app(settings, plan_fn=quick_plan, upload_fn=recording_upload))


def _planned(client: TestClient) -> str:
    mid: str = client.post("/v1/missions", json=demo_mission()).json()["id"]
    wait_for(client, mid, ("done",))
    return mid


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TestClient, str]]:
    """One service with default settings and a planned mission, shared by the URL cases."""
    with _client(tmp_path_factory.mktemp("links")) as client:
        yield client, _planned(client)


def _vehicles(first: dict[str, Any]) -> dict[str, Any]:
    return {"vehicles": {UAVS[0]: first, **{u: {"url": f"udpout://127.0.0.1:{14541 + i}"}
                                            for i, u in enumerate(UAVS[1:])}}}


REFUSED = [
    ("tcpout://169.254.169.254:80", "not_allowed"),  # a cloud metadata address
    ("udpout://8.8.8.8:53", "not_allowed"),
    ("udpin://0.0.0.0:14550", "bind_all"),
    ("udpin://:14550", "bind_all"),
    ("udpin://[::]:14550", "bind_all"),
    ("udpin://:::14550", "bind_all"),
    ("udpout://127.0.0.1:0", "bad_port"),
    ("udpout://127.0.0.1:99999", "bad_port"),
    ("udpout://127.0.0.1:abc", "bad_port"),
    ("udpout://127.0.0.1", "bad_port"),
    ("tcpout://vehicle.example:5760", "not_allowed"),  # a host name: resolved where? by whom? refused
    ("udpout://127.0.0.1:14550/x", "bad_port"),
    ("udpout://user@127.0.0.1:14550", "bad_host"),
    ("udpout://[::1]:14540", "bad_host"),  # pymavlink's UDP and TCP links take IPv4 host:port only
]


@pytest.mark.parametrize(("url", "kind"), REFUSED)
def test_links_outside_the_allow_list_are_refused_at_validation(
    planned: tuple[TestClient, str], url: str, kind: str
) -> None:
    client, mid = planned
    before = len(client.get(f"/v1/missions/{mid}/uploads").json()["items"])
    r = client.post(f"/v1/missions/{mid}/uploads", json=_vehicles({"url": url}))
    assert r.status_code == 422, r.text
    problems = {p["path"]: p for p in r.json()["problems"]}
    assert f"vehicles.{UAVS[0]}.url" in problems, r.json()
    assert problems[f"vehicles.{UAVS[0]}.url"]["kind"] == kind, r.json()
    assert len(client.get(f"/v1/missions/{mid}/uploads").json()["items"]) == before  # nothing stored
    assert all(sent[UAVS[0]]["url"] != url for sent in SENT)  # nothing sent


@pytest.mark.parametrize("url", ["udpout://127.0.0.1:14540", "udpin://127.0.0.1:14550", "tcpout://127.0.0.2:5760",
                                 "tcp://localhost:5760"])
def test_loopback_links_are_allowed_by_default(planned: tuple[TestClient, str], url: str) -> None:
    client, mid = planned
    r = client.post(f"/v1/missions/{mid}/uploads", json=_vehicles({"url": url}))
    assert r.status_code == 202, r.text


def test_configured_networks_widen_the_allow_list(tmp_path: Path) -> None:
    with _client(tmp_path, vehicle_networks=["10.20.0.0/16"]) as client:
        mid = _planned(client)
        lan = {"vehicles": {u: {"url": f"udpout://10.20.3.{4 + i}:14550"} for i, u in enumerate(UAVS)}}
        assert client.post(f"/v1/missions/{mid}/uploads", json=lan).status_code == 202
        r = client.post(f"/v1/missions/{mid}/uploads", json=_vehicles({"url": "udpout://10.20.3.4:14550"}))
        assert r.status_code == 422 and "vehicle_networks" in r.text  # loopback was replaced, not added to
        assert {p["path"] for p in r.json()["problems"]} == {f"vehicles.{u}.url" for u in UAVS[1:]}


def test_configured_vehicles_are_named_by_reference(tmp_path: Path) -> None:
    """A vehicle in the settings may have any link (the operator wrote it), e.g. listening on all interfaces."""
    vehicles = {"copter-7": {"url": "udpin://0.0.0.0:14550", "autopilot": "ardupilot", "system_id": 7}}
    with _client(tmp_path, vehicles=vehicles) as client:
        mid = _planned(client)
        SENT.clear()
        r = client.post(f"/v1/missions/{mid}/uploads", json=_vehicles({"vehicle": "copter-7"}))
        assert r.status_code == 202, r.text
        deadline = time.monotonic() + 20
        while not SENT:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        sent = SENT[0][UAVS[0]]
        assert (sent["url"], sent["autopilot"], sent["system_id"]) == ("udpin://0.0.0.0:14550", "ardupilot", 7)
        # the same URL typed into a request is the configured vehicle's: allowed
        assert client.post(f"/v1/missions/{mid}/uploads",
                           json=_vehicles({"url": "udpin://0.0.0.0:14550"})).status_code == 202
        r = client.post(f"/v1/missions/{mid}/uploads", json=_vehicles({"vehicle": "copter-8"}))
        assert r.status_code == 422
        assert {(p["path"], p["kind"]) for p in r.json()["problems"]} == {(f"vehicles.{UAVS[0]}.vehicle", "unknown")}
        r = client.post(f"/v1/missions/{mid}/uploads",
                        json=_vehicles({"vehicle": "copter-7", "url": "udpout://127.0.0.1:1"}))
        assert r.status_code == 422 and r.json()["problems"][0]["path"].startswith(f"vehicles.{UAVS[0]}"), r.text
        r = client.post(f"/v1/missions/{mid}/uploads", json=_vehicles({}))
        assert r.status_code == 422 and r.json()["problems"][0]["path"].startswith(f"vehicles.{UAVS[0]}"), r.text


def test_settings_check_the_configured_vehicles() -> None:
    with pytest.raises(ValueError, match="copter-1"):
        ServiceSettings(vehicles={"copter-1": {"url": "udpout://127.0.0.1:99999"}})
    with pytest.raises(ValueError, match="signing key"):
        ServiceSettings(vehicles={"copter-1": {"url": "udpout://127.0.0.1:14550", "signing_key": "nope"}})
    with pytest.raises(ValueError, match="vehicle_networks"):
        ServiceSettings(vehicle_networks=["10.0.0.300/8"])


def test_the_cli_keeps_full_freedom() -> None:
    """`gcs upload` takes the link the operator types: the service's policy is not in the link layer."""
    for url in ("udpin://0.0.0.0:14550", "tcpout://169.254.169.254:80", "udpout://8.8.8.8:53"):
        assert parse_url(url).port in (14550, 80, 53)
