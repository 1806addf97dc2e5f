"""Trajectory -> mission items: chord tolerance, take-off / landing, holds, speeds, limits, personalities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mavlink.builder import (
    BuildOptions,
    MissionBuildError,
    MissionTooLarge,
    build_mission,
    polyline_deviation,
    simplify,
    waypoint_nav,
)
from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
from gcs.mavlink.items import Cmd
from planner.model import Mission, Plan, Trajectory, UavPlan


def _nav_points(built_items: list, mission: Mission) -> np.ndarray:  # type: ignore[type-arg]
    """Local ENU of the nav items (take-off, waypoints), decoded back from lat / lon independently."""
    frame = LocalFrame.of(mission.origin)
    dz = mission.depot.position[2]
    pts = []
    for it in built_items:
        if it.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_SPLINE_WAYPOINT, Cmd.NAV_TAKEOFF) and it.frame != 0:
            e, n, _ = frame.to_local(np.array([it.x / 1e7, it.y / 1e7, mission.origin.alt + it.z + dz]))
            pts.append([e, n, it.z + dz])
    return np.asarray(pts)


def _spiral_plan(mission: Mission, turns: float = 1.5, radius: float = 80.0) -> Plan:
    """A UAV on a climbing spiral around the depot at 8 m/s, ending at task t04's height over the depot."""
    dx, dy, _ = mission.depot.position
    t = np.arange(0.0, 2 * math.pi * radius * turns / 8.0, 0.1)
    a = t * 8.0 / radius
    pos = np.stack([dx + radius * (np.cos(a) - 1), dy + radius * np.sin(a), 5 + t * 0.3], -1)
    vel = np.gradient(pos, t, axis=0)
    traj = Trajectory(t=list(t), position=[tuple(p) for p in pos], velocity=[tuple(v) for v in vel])
    up = UavPlan(uav="uav1", tasks=[], route_cost=float(t[-1]), trajectory=traj)
    return Plan(mission="spiral", objective={"F": 0, "makespan": 0, "total_cost": 0, "imbalance_cv": 0},
                uavs=[up])


@pytest.mark.parametrize("tol", [0.25, 1.0, 4.0])
def test_waypoint_polyline_stays_within_the_chord_tolerance(mission: Mission, tol: float) -> None:
    plan = _spiral_plan(mission)
    built = build_mission(plan.uavs[0], mission, "px4", BuildOptions(chord_tolerance=tol))
    pts = _nav_points(built.items, mission)
    traj = np.asarray(plan.uavs[0].trajectory.position)  # type: ignore[union-attr]
    # every trajectory sample after the take-off climb lies within tol of the decoded waypoint polyline
    start = int(np.argmax(np.linalg.norm(traj - pts[1], axis=1) < 1e-3 + tol)) if len(pts) > 1 else 0
    dev = polyline_deviation(traj[start:], pts[1:])
    assert dev <= tol + 0.02  # 0.02: the 1e-7 degree quantisation of lat / lon
    assert built.max_deviation <= tol + 1e-9


def test_smaller_tolerance_needs_more_waypoints(mission: Mission) -> None:
    plan = _spiral_plan(mission)
    counts = [len(build_mission(plan.uavs[0], mission, "px4", BuildOptions(chord_tolerance=t)).items)
              for t in (0.2, 1.0, 5.0)]
    assert counts[0] > counts[1] > counts[2]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(0, 50)), min_size=2, max_size=60),
       st.floats(0.05, 10))
def test_simplify_keeps_ends_and_bounds_every_point(points: list[tuple[float, float, float]], tol: float) -> None:
    p = np.asarray(points)
    keep = simplify(p, tol)
    assert keep[0] == 0 and keep[-1] == len(p) - 1 and keep == sorted(set(keep))
    assert polyline_deviation(p, p[keep]) <= tol + 1e-9


def test_mission_shape_per_personality(plan: Plan, mission: Mission) -> None:
    px4 = build_mission(plan.uavs[0], mission, "px4")
    apm = build_mission(plan.uavs[0], mission, "ardupilot")
    assert px4.items[0].command == Cmd.NAV_TAKEOFF and math.isnan(px4.items[0].param4)
    assert apm.items[0].command == Cmd.NAV_WAYPOINT and apm.items[0].frame == 0  # home at seq 0
    assert apm.items[0].z == pytest.approx(mission.origin.alt + mission.depot.position[2])
    assert apm.items[1].command == Cmd.NAV_TAKEOFF
    for built in (px4, apm):
        assert built.items[-1].command == Cmd.NAV_LAND
        assert [it.seq for it in built.items] == list(range(len(built.items)))
        depot = LocalFrame.of(mission.origin).to_geodetic(np.asarray(mission.depot.position))
        assert abs(built.items[-1].x / 1e7 - depot[0]) < 2e-7 and abs(built.items[-1].y / 1e7 - depot[1]) < 2e-7
        assert all(it.frame == 6 for it in built.items if it.command in (16, 21, 22) and it.seq > 0)


def test_holds_and_whole_seconds_on_ardupilot(plan: Plan, mission: Mission) -> None:
    odd = Mission.model_validate({**mission.model_dump(by_alias=True), "tasks": [
        {**t.model_dump(), "service_time": t.service_time + 0.4} for t in mission.tasks]})
    services = {t.id: t.service_time for t in odd.tasks}
    for autopilot in ("px4", "ardupilot"):
        built = build_mission(plan.uavs[0], odd, autopilot)  # type: ignore[arg-type]
        holds = [it.param1 for it in built.items if it.command == Cmd.NAV_WAYPOINT and it.param1 > 0]
        want = [services[t] for t in plan.uavs[0].tasks]
        if autopilot == "ardupilot":
            want = [float(math.ceil(w)) for w in want]
        assert holds == pytest.approx(want)


def test_a_deconfliction_hold_in_the_plan_is_flown_as_a_longer_hold(plan: Plan, mission: Mission) -> None:
    """Stage 3 may hover a UAV longer at a task (Leg.hold); the waypoint holds that long, not just the service."""
    up = plan.uavs[0]
    first = up.tasks[0]
    services = {t.id: t.service_time for t in mission.tasks}
    legs = [leg.model_copy(update={"hold": services.get(leg.to, 0.0) + (7.3 if leg.to == first else 0.0)})
            for leg in up.legs]
    longer = up.model_copy(update={"legs": legs})
    for autopilot, extra in (("px4", 7.3), ("ardupilot", 8.0)):
        built = build_mission(longer, mission, autopilot)  # type: ignore[arg-type]
        holds = [it.param1 for it in built.items if it.command == Cmd.NAV_WAYPOINT and it.param1 > 0]
        want = [services[t] + (extra if t == first else 0.0) for t in up.tasks]
        assert holds == pytest.approx([w for w in want if w > 0])


def test_mean_speeds_are_predicted_to_run_late_on_a_real_autopilot(plan: Plan, mission: Mission) -> None:
    """The plan's mean speeds ignore the stacks' take-off, stops and jerk: the navigation model says late."""
    for up in plan.uavs:
        built = build_mission(up, mission, options=BuildOptions(speeds="mean"))
        assert built.predicted_duration > built.planned_duration


def test_speeds_keep_the_planned_timing(plan: Plan, mission: Mission) -> None:
    """Per span the slowest speed that keeps the plan's time, within the vehicle's limits (MISSION_HEADROOM
    over the UAV's: room to make up the ramps, the take-off and the landing the plan does not have)."""
    from gcs.mavlink.builder import MISSION_HEADROOM

    for up in plan.uavs:
        built = build_mission(up, mission, options=BuildOptions(speeds="model"))
        speeds = [it.param2 for it in built.items if it.command == Cmd.DO_CHANGE_SPEED]
        uav = next(u for u in mission.fleet if u.id == up.uav)
        assert speeds and max(speeds) <= MISSION_HEADROOM * uav.max_speed + 1e-9 and min(speeds) > 0
        assert all(it.param1 == 1 and it.param3 == -1 for it in built.items if it.command == Cmd.DO_CHANGE_SPEED)
        assert [leg.to for leg in built.legs] == [*up.tasks, "depot"]
        # every task reached on the plan's clock: a span's landing or stop made up on its earlier legs too
        planned = np.cumsum([leg.planned for leg in built.legs])
        predicted = np.cumsum([leg.predicted for leg in built.legs])
        assert predicted == pytest.approx(planned, rel=0.08), built.legs
        assert built.predicted_duration == pytest.approx(up.trajectory.t[-1], rel=0.05)  # type: ignore[union-attr]


def test_item_limit_refuses_or_thins(mission: Mission) -> None:
    plan = _spiral_plan(mission)
    fine = BuildOptions(chord_tolerance=0.05, item_limit=40)
    with pytest.raises(MissionTooLarge, match="holds at most 40"):
        build_mission(plan.uavs[0], mission, "px4", fine)
    thinned = build_mission(plan.uavs[0], mission, "px4", BuildOptions(chord_tolerance=0.05, item_limit=40,
                                                                         thin_to_fit=True))
    assert len(thinned.items) <= 40 and thinned.chord_tolerance > 0.05
    assert any("thinned" in n for n in thinned.notes)


def test_splines_only_for_ardupilot(mission: Mission) -> None:
    plan = _spiral_plan(mission)
    apm = build_mission(plan.uavs[0], mission, "ardupilot", BuildOptions(splines=True))
    px4 = build_mission(plan.uavs[0], mission, "px4", BuildOptions(splines=True))
    assert any(it.command == Cmd.NAV_SPLINE_WAYPOINT for it in apm.items)
    assert not any(it.command == Cmd.NAV_SPLINE_WAYPOINT for it in px4.items)


def test_amsl_frame(plan: Plan, mission: Mission) -> None:
    built = build_mission(plan.uavs[0], mission, "px4", BuildOptions(altitude_frame=AltitudeFrame.AMSL))
    takeoff = built.items[0]
    assert takeoff.frame == 5 and takeoff.z == pytest.approx(mission.origin.alt + 30.0, abs=0.5)


def test_bad_plans_get_clear_errors(plan: Plan, mission: Mission) -> None:
    with pytest.raises(MissionBuildError, match="no sampled trajectory"):
        build_mission(plan.uavs[0].model_copy(update={"trajectory": None}), mission)
    with pytest.raises(MissionBuildError, match="not in the mission's fleet"):
        build_mission(plan.uavs[0].model_copy(update={"uav": "ghost"}), mission)
    with pytest.raises(MissionBuildError, match="never reaches task t02"):
        build_mission(plan.uavs[0].model_copy(update={"tasks": ["t02"]}), mission)
    with pytest.raises(ValueError, match="chord_tolerance"):
        BuildOptions(chord_tolerance=0)


def test_px4_stops_over_the_pad_before_landing(plan: Plan, mission: Mission) -> None:
    """Where the trajectory reaches land_altitude away from the depot, PX4 gets a last waypoint over the depot,
    accepted within pad_acceptance_radius and held pad_hold (NAV_LAND descends while it closes on the pad), its
    last leg at pad_approach_speed from where the vehicle can brake to it; ArduCopter (whose NAV_LAND flies to
    the pad first) does not."""
    options = BuildOptions()
    x, y, z = mission.depot.position  # the example plans land vertically: their pad 5 m off makes the approach
    mission = mission.model_copy(update={"depot": mission.depot.model_copy(update={"position": (x + 5.0, y, z)})})
    approaches = slow = 0
    for up in plan.uavs:
        px4 = build_mission(up, mission, "px4", options)
        last_wp = [it for it in px4.items if it.command == Cmd.NAV_WAYPOINT][-1]
        assert px4.items[-1].command == Cmd.NAV_LAND
        end = _nav_points(px4.items, mission)[-1]
        depot = np.asarray(mission.depot.position)
        assert up.trajectory is not None
        p = np.asarray(up.trajectory.position)
        low = np.flatnonzero(p[:, 2] - depot[2] >= options.land_altitude)
        shallow = float(np.linalg.norm(p[low[-1], :2] - depot[:2])) > options.pad_acceptance_radius
        if shallow:
            assert np.linalg.norm(end[:2] - depot[:2]) < 0.01, end
            assert (last_wp.param1, last_wp.param2) == (options.pad_hold, options.pad_acceptance_radius)
            approaches += 1
            # flown slowly from where the vehicle can brake to the approach speed (else from where it is 1 m up)
            k = px4.items.index(last_wp)
            if px4.items[k - 1].command == Cmd.DO_CHANGE_SPEED:
                assert px4.items[k - 1].param2 == options.pad_approach_speed
                nav = waypoint_nav(next(u for u in mission.fleet if u.id == up.uav), "px4")
                start = _nav_points(px4.items, mission)[-2]
                need = nav.brake_distance(nav.speed_xy, options.pad_approach_speed)
                assert np.linalg.norm(start[:2] - depot[:2]) >= need
                slow += 1
        ardu_end = _nav_points(build_mission(up, mission, "ardupilot", options).items, mission)[-1]
        assert np.linalg.norm(ardu_end[:2] - p[low[-1], :2]) < 0.01  # ArduCopter: where the trajectory is 1 m up
    assert approaches and slow  # the example plan lands on a slope somewhere


def test_px4_comes_slowly_into_a_task_it_leaves_backwards() -> None:
    """PX4 overshoots a stop by ~3 m (SIH v1.16): a held task the route leaves backwards gets a slow last leg
    (pad_approach_speed, from where the vehicle can brake to it); ArduCopter's mission is unchanged by it."""
    from planner.pipeline import plan_mission
    from tests.sitl.flying import city_mission

    options = BuildOptions(speeds="model")
    for ap in ("px4", "ardupilot"):
        mission = city_mission(ap)  # t002 and t001 are out-and-back tasks
        up = plan_mission(mission).uavs[0]
        items = build_mission(up, mission, ap, options).items
        tasks = {t.id: np.asarray(t.position) for t in mission.tasks}
        points = _nav_points(items, mission)
        navs = [i for i, it in enumerate(items)  # the items _nav_points decodes, in order
                if it.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_SPLINE_WAYPOINT, Cmd.NAV_TAKEOFF) and it.frame != 0]
        slow = []
        for tid, pos in tasks.items():
            k = int(np.argmin([np.linalg.norm(q - pos) for q in points]))
            before = items[navs[k] - 1]
            if before.command == Cmd.DO_CHANGE_SPEED and before.param2 == options.pad_approach_speed:
                slow.append(tid)
                nav = waypoint_nav(next(u for u in mission.fleet if u.id == up.uav), "px4")
                assert np.linalg.norm(points[k - 1][:2] - pos[:2]) >= nav.brake_distance(nav.speed_xy, 2.0)
        assert sorted(slow) == (["t001", "t002"] if ap == "px4" else []), (ap, slow)
