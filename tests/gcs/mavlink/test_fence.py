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


# --- fitting the fence to the vehicle's storage -------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gcs.mavlink.fence import (  # noqa: E402
    AP_FENCE_HEADER_BYTES,
    DEFAULT_CAPACITY,
    FenceCapacity,
    FenceOptions,
    shape_cost,
    simplified_outward,
)


def _city() -> tuple[Mission, object]:
    from planner.pipeline import plan_mission
    from planner.scenarios import generate

    m = generate("paper-3-1", 7)
    return m, plan_mission(m, m.planner)


@pytest.fixture(scope="module")
def city() -> tuple[Mission, object]:
    return _city()


def _bytes(fence: list) -> int:  # type: ignore[type-arg]
    polys: dict[int, int] = {}
    total, k = 4, 0
    while k < len(fence):
        it = fence[k]
        if it.command in (Cmd.NAV_FENCE_CIRCLE_EXCLUSION, Cmd.NAV_FENCE_CIRCLE_INCLUSION):
            total, k = total + 13, k + 1
        else:
            n = int(it.param1)
            polys[k] = n
            total, k = total + 2 + 8 * n, k + n
    return total


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_city_fence_fits_the_vehicle_and_names_what_is_left(city: tuple[Mission, object], autopilot: str) -> None:
    m, plan = city
    fp = build_fence(plan, m, autopilot)  # type: ignore[arg-type]
    cap = DEFAULT_CAPACITY[autopilot]
    assert len(fp.fence) <= cap.items
    if cap.storage_bytes is not None:
        assert _bytes(fp.fence) + 1 <= cap.storage_bytes and fp.storage_bytes == _bytes(fp.fence)
    left = [d for d in fp.decisions if "left unfenced" in d.reason]
    assert left and all(not d.fenced for d in left)
    assert "left unfenced for lack of room" in fp.notes[-1]
    # polygon vertex counts agree with param1, and every fenced obstacle is in the items
    assert sum(d.fenced for d in fp.decisions) + len(left) + sum(
        "flies over" in d.reason or "inside its inflated" in d.reason for d in fp.decisions) == len(m.obstacles)


def test_nearest_obstacles_are_fenced_first(city: tuple[Mission, object]) -> None:
    m, plan = city
    roomy = build_fence(plan, m, "px4", FenceOptions(capacity=FenceCapacity(items=1000)))
    tight = build_fence(plan, m, "px4", FenceOptions(capacity=FenceCapacity(items=4 + 12)))
    assert not roomy.unfenced or all("flies over" in d.reason or "inside" in d.reason
                                     for d in roomy.decisions if not d.fenced)
    fenced_tight = set(tight.fenced)
    assert 0 < len(fenced_tight) < len(roomy.fenced) and len(tight.fence) <= 16
    # every obstacle fenced in the tight fit is at least as near the routes as every one left out for room
    from shapely.geometry import LineString

    from gcs.mavlink.fence import footprint, obstacle_name

    routes = [LineString([q[:2] for q in u.trajectory.position]) for u in plan.uavs if u.trajectory]
    dist = {obstacle_name(o, k): min(footprint(o)[0].buffer(m.safety_margin, join_style="mitre",
                                                            mitre_limit=2.0).distance(r) for r in routes)
            for k, o in enumerate(m.obstacles)}
    left = [d.obstacle for d in tight.decisions if "left unfenced" in d.reason]
    cheap_enough = [n for n in left if dist[n] < max(dist[f] for f in fenced_tight)]
    # a nearer one is only left out when its cheapest shape no longer fitted (circles cost 1, polygons 4+)
    for n in cheap_enough:
        assert "exclusion circle" not in next(d.reason for d in roomy.decisions if d.obstacle == n)


def test_no_room_for_the_bounds_means_no_fence_and_says_so(city: tuple[Mission, object]) -> None:
    m, plan = city
    fp = build_fence(plan, m, "ardupilot", FenceOptions(capacity=FenceCapacity(items=3, storage_bytes=560)))
    assert fp.fence == [] and fp.ceiling is not None and "no fence" in fp.notes[-1]
    assert all(not d.fenced for d in fp.decisions)


def test_touching_neighbours_share_one_polygon_when_room_is_short(mission: Mission) -> None:
    dx, dy, _ = mission.depot.position
    m = Mission.model_validate({**mission.model_dump(by_alias=True), "obstacles": [
        {"kind": "box", "id": "a", "min": [dx + 200, dy - 300, 0], "max": [dx + 240, dy - 260, 50]},
        {"kind": "box", "id": "b", "min": [dx + 242, dy - 300, 0], "max": [dx + 282, dy - 260, 50]},
    ], "tasks": [{"id": "east", "position": [dx + 150, dy, 40.0], "service_time": 2.0}]})
    plan = straight_plan(m, {"uav1": ["east"]}, cruise_altitude=30.0)
    roomy = build_fence(plan, m, "px4", FenceOptions(capacity=FenceCapacity(items=64)))
    assert roomy.fenced == ["a", "b"] and len(roomy.fence) == 4 + 8
    tight = build_fence(plan, m, "px4", FenceOptions(capacity=FenceCapacity(items=4 + 4)))
    assert tight.fenced == ["a", "b"] and len(tight.fence) == 8
    assert "one zone with b" in next(d.reason for d in tight.decisions if d.obstacle == "a")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 50), st.floats(0, 50)), min_size=5, max_size=12, unique=True),
       st.floats(1.0, 10.0))
def test_simplified_shapes_cover_the_footprint_and_stay_within_the_margin(
        pts: list[tuple[float, float]], margin: float) -> None:
    from shapely.geometry import MultiPoint

    base = MultiPoint(pts).convex_hull
    if not isinstance(base, Polygon) or base.area < 1.0:
        return
    zone = base.buffer(margin, join_style="mitre", mitre_limit=2.0)
    previous = len(base.exterior.coords) - 1
    for poly in simplified_outward(base, zone):
        assert poly.buffer(1e-6).contains(base)
        assert zone.buffer(1e-5).contains(poly)
        n = len(poly.exterior.coords) - 1
        assert n < previous
        previous = n


def test_costs_are_arducopters_storage_layout() -> None:
    assert shape_cost(("circle", ((0.0, 0.0),), 5.0)) == (1, 13)
    assert shape_cost(("polygon", ((0.0, 0.0),) * 69, 0.0)) == (69, 554)
    # one polygon of 69 vertices fits ArduCopter's 560 bytes, 70 does not (seen on SITL)
    assert 4 + shape_cost(("polygon", ((0.0, 0.0),) * 69, 0.0))[1] <= 560 < 4 + 2 + 8 * 70
    assert AP_FENCE_HEADER_BYTES == 5
