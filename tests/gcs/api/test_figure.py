"""The viewer's timeline: legs, services and deconfliction holds where the plan puts them."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.api.figure import gantt_figure, timeline
from planner.model import Mission
from tests.support.plans import straight_plan

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def mission() -> Mission:
    return Mission.model_validate_json((ROOT / "configs/missions/example.json").read_text())


def test_a_deconfliction_hold_is_its_own_bar_and_shifts_what_follows(mission: Mission) -> None:
    plan = straight_plan(mission, {"uav1": ["t01", "t06"]}, cruise_altitude=30.0)
    service = {t.id: t.service_time for t in mission.tasks}
    before = timeline(plan, mission)["uav1"]
    assert [b["kind"] for b in before] == ["leg", "service", "leg", "service", "leg"]  # a plan without holds
    legs = plan.uavs[0].legs
    legs[0] = legs[0].model_copy(update={"hold": service["t01"] + 5.0})
    legs[1] = legs[1].model_copy(update={"hold": service["t06"]})
    legs[2] = legs[2].model_copy(update={"hold": 0.0})
    after = timeline(plan, mission)["uav1"]
    assert [b["kind"] for b in after] == ["leg", "service", "hold", "leg", "service", "leg"]
    hold = after[2]
    assert hold["duration"] == pytest.approx(5.0) and hold["start"] == pytest.approx(after[1]["start"] + service["t01"])
    assert after[3]["start"] == pytest.approx(before[2]["start"] + 5.0)
    kinds = {t.meta["kind"] for t in gantt_figure(plan, mission).data}
    assert kinds == {"leg", "service", "hold"}
