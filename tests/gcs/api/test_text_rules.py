"""Ids and names: printable text only, refused at their JSON path; free text escaped where it is drawn."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from gcs.api.figure import figures_json
from gcs.api.text import bad_character, markup_escaped
from planner.model import Mission
from tests.gcs.api.helpers import demo_mission, wait_for
from tests.gcs.api.standin import quick_plan

HOSTILE = ["t\u202eRTL\u0001\u0000", "evil\u0000\u0007\r\n<script>", "a\u2066b", "\u200fx", "tab\there", "\ufeffbom"]


@pytest.mark.parametrize("text", HOSTILE)
def test_bad_characters_are_named(text: str) -> None:
    why = bad_character(text)
    assert why is not None and "U+" in why


@given(st.text())
def test_the_rule_is_printable_text(text: str) -> None:
    assert (bad_character(text) is None) == text.isprintable()


def test_ids_and_names_with_control_or_bidi_characters_are_refused_by_path(client: TestClient) -> None:
    body = demo_mission("evil\u0000\u0007\r\n<script>")
    body["tasks"][0]["id"] = "t\u202eRTL\u0001\u0000"
    body["fleet"][1]["id"] = "uav\u2067"
    body["obstacles"] = [{"kind": "box", "id": "box\u0085", "min": [10, 10, 0], "max": [20, 20, 10]}]
    r = client.post("/v1/missions", json=body)
    assert r.status_code == 422, r.text
    problems = {p["path"]: p for p in r.json()["problems"] if p["kind"] == "bad_character"}
    assert set(problems) == {"name", "tasks[0].id", "fleet[1].id", "obstacles[0].id"}, r.json()
    assert "U+202E" in problems["tasks[0].id"]["message"] or "U+0001" in problems["tasks[0].id"]["message"]
    assert "U+2067" in problems["fleet[1].id"]["message"]
    assert client.get("/v1/missions").json()["total"] == 0  # nothing stored


def test_upload_uav_ids_follow_the_same_rule(client: TestClient) -> None:
    mid = client.post("/v1/missions", json=demo_mission()).json()["id"]
    wait_for(client, mid, ("done",))
    r = client.post(f"/v1/missions/{mid}/uploads", json={"vehicles": {"uav\u202e1": {"url": "udpout://127.0.0.1:1"}}})
    assert r.status_code == 422 and "U+202E" in r.text, r.text


def test_free_text_is_escaped_in_the_viewer_figures() -> None:
    body = demo_mission('<img src=x onerror="alert(1)">&amp;<b>')
    body["tasks"][0]["id"] = "<script>t</script>"
    body["fleet"][0]["id"] = "<a href='javascript:alert(1)'>u</a>"
    mission = Mission.model_validate(body)
    fig = json.loads(figures_json(quick_plan(mission), mission))
    rendered = json.dumps({k: fig[k] for k in ("scene", "gantt")})
    shown = []
    for part in (fig["scene"], fig["gantt"]):
        shown.append(part["layout"].get("title", {}).get("text", ""))
        for trace in part["data"]:
            shown += [str(trace.get("name", "")), str(trace.get("hovertemplate", ""))]
            shown += [str(t) for t in (trace.get("text") or [])] + [str(y) for y in (trace.get("y") or [])]
    for text in shown:
        assert "<img" not in text and "<script" not in text and "<a " not in text, text
    assert markup_escaped("<script>t</script>") in rendered
    assert markup_escaped(body["fleet"][0]["id"]) in rendered
    assert fig["uavs"][0] == body["fleet"][0]["id"]  # data (not drawn) stays as it is
