"""Shared steps of the API tests."""

from __future__ import annotations

import time
from typing import Any

from fastapi.testclient import TestClient

from planner.scenarios import generate


def demo_mission(name: str | None = None, seed: int = 1) -> dict[str, Any]:
    body = generate("demo", seed).model_dump(mode="json", by_alias=True)
    if name is not None:
        body["name"] = name
    return body


def wait_for(client: TestClient, mission_id: str, states: tuple[str, ...], timeout: float = 60.0,
             headers: dict[str, str] | None = None) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"/v1/missions/{mission_id}", headers=headers or {})
        assert r.status_code == 200, r.text
        body: dict[str, Any] = r.json()
        if body["status"] in states:
            return body
        assert time.monotonic() < deadline, f"mission {mission_id} stuck in {body}"
        time.sleep(0.05)
