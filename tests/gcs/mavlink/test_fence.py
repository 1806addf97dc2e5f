"""Fence and rally: bounds as inclusion polygon, only obstacles no route flies over become exclusion zones."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from gcs.mavlink.fence import build_fence
from gcs.mavlink.geodesy import LocalFrame
from gcs.mavlink.items import Cmd
from planner.model import Mission
from tests.support.plans import straight_plan


@pytest.fixture(scope="module")
def fenced_mission(mission: Mission) -> Mission:
    dx, dy, _ = mission.depot.position
    return Mission.model_validate({**mission.model_dump(by_alias=True), "obstacles": [
        {"kind": "box", "id": "far-box", "min": [dx + 200, dy - 300, 0], "max": [dx + 260, dy - 240, 50]},
        {"kind": "cylinder", "id": "far-tower", "center": [dx - 300, dy - 300], "radius": 20, "z_min": 0,
         "z_max": 80},
        {"kind": "box", "id": "under-route", "min": [dx + 30, dy - 10, 0], "max": [dx + 50, dy + 10, 10]},
        {"kind": "prism", "id": "near-task", "polygon": [[115, 820], [125, 820], [125, 840]], "z_min": 0,
         "z_max": 20},
    ], "tasks": [
        {"id": "east", "position": [dx + 150, dy, 40.0], "service_time": 2.0},
        {"id": "t01", "position": [120.0, 830.0, 40.0], "service_time": 1.0}]})


def test_fence_decisions_and_items(fenced_mission: Mission) -> None:
    m = fenced_mission
    plan = straight_plan(m, {"uav1": ["east"], "uav2": ["t01"]}, cruise_altitude=30.0)
    fp = build_fence(plan, m, "ardupilot")
    by_name = {d.obstacle: d for d in fp.decisions}
    assert by_name["far-box"].fenced and by_name["far-tower"].fenced
    assert not by_name["under-route"].fenced and "uav1 flies over it" in by_name["under-route"].reason
    assert not by_name["near-task"].fenced and "task t01" in by_name["near-task"].reason
    assert fp.fenced == ["far-box", "far-tower"]
    cmds = [it.command for it in fp.fence]
    assert cmds[:4] == [Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4
    assert cmds.count(Cmd.NAV_FENCE_CIRCLE_EXCLUSION) == 1 and cmds[-1] == Cmd.NAV_FENCE_CIRCLE_EXCLUSION
    circle = fp.fence[-1]
    assert circle.param1 == pytest.approx(20 + m.safety_margin)
    poly = [it for it in fp.fence if it.command == Cmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION]
    assert len(poly) >= 4 and all(it.param1 == len(poly) for it in poly)
    assert [it.seq for it in fp.fence] == list(range(len(fp.fence)))
    assert fp.ceiling == ("FENCE_ALT_MAX", m.bounds.max[2] - m.depot.position[2])
    assert len(fp.rally) == 1 and fp.rally[0].command == Cmd.NAV_RALLY_POINT and fp.rally[0].mission_type == 2

    # the exclusion polygon covers the box inflated by the margin, and no flown path touches any zone
    frame = LocalFrame.of(m.origin)
    local = [frame.to_local(np.array([it.x / 1e7, it.y / 1e7, m.origin.alt]))[:2] for it in poly]
    zone = Polygon(local)
    box = Polygon([(m.depot.position[0] + 200, m.depot.position[1] - 300), (m.depot.position[0] + 260,
                   m.depot.position[1] - 300), (m.depot.position[0] + 260, m.depot.position[1] - 240),
                   (m.depot.position[0] + 200, m.depot.position[1] - 240)])
    assert zone.buffer(1e-2).contains(box.buffer(m.safety_margin, join_style="mitre"))
    centre = frame.to_local(np.array([circle.x / 1e7, circle.y / 1e7, m.origin.alt]))[:2]
    for up in plan.uavs:
        line = LineString([p[:2] for p in up.trajectory.position])  # type: ignore[union-attr]
        assert not line.intersects(zone)
        assert not line.intersects(Point(centre).buffer(circle.param1))


def test_px4_ceiling_parameter(fenced_mission: Mission) -> None:
    plan = straight_plan(fenced_mission, {"uav1": ["east"]}, cruise_altitude=30.0)
    assert build_fence(plan, fenced_mission, "px4").ceiling[0] == "GF_MAX_VER_DIST"  # type: ignore[index]
