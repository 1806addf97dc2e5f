"""Re-planning when vehicles drop out (planner.replan): nothing lost, nothing re-flown, the rest untouched.

Two named fixture missions, each planned once by the pipeline with a path store the re-plans reuse:
``city16`` (the paper's city, 16 tasks, 4 UAVs; one UAV idle on the ground) and ``demo`` (8 tasks,
3 UAVs). States come from the plan itself (``states_at``) at any share of the makespan, so vehicles
are caught mid-leg, hovering at a task, on the ground before take-off or after landing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from planner.context import PlanContext
from planner.model import Mission, Plan
from planner.paths.pathdb import MemoryPathStore, StoredPath
from planner.pipeline import plan_mission
from planner.replan import Replan, ReplanOptions, VehicleState, replan, state_from_plan, states_at
from planner.scenarios import generate
from planner.world import World, certify

FloatArray = NDArray[np.float64]


class CountingStore(MemoryPathStore):
    """A MemoryPathStore that counts what is written to it (a warm re-plan writes no task pair)."""

    def __init__(self) -> None:
        super().__init__()
        self.writes = 0

    def put_many(self, items: Mapping[str, StoredPath]) -> None:
        self.writes += len(items)
        super().put_many(items)


class Planned:
    """A fixture mission, its plan, the store it was planned with and its world."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.store = CountingStore()
        self.plan = plan_mission(mission, context=PlanContext(store=self.store))
        self.world = World.from_mission(mission)

    def at(self, share: float) -> dict[str, VehicleState]:
        return states_at(self.mission, self.plan, share * self.plan.objective.makespan)

    def busiest(self, states: Mapping[str, VehicleState]) -> str:
        return max(states.values(), key=lambda s: (len(s.remaining), s.uav)).uav


@pytest.fixture(scope="module")
def city16() -> Planned:
    return Planned(generate("paper-16-4", 2))


@pytest.fixture(scope="module")
def demo() -> Planned:
    return Planned(generate("demo", 1))


def _positions(plan: Plan, uavs: Sequence[str], t: FloatArray) -> FloatArray:
    """(T, len(uavs), 3) positions of the flights at times t (NaN where on the ground)."""
    by = {up.uav: up for up in plan.uavs}
    out = np.full((len(t), len(uavs), 3), np.nan)
    for j, u in enumerate(uavs):
        tr = by[u].trajectory
        if tr is None:
            continue
        ts, pos = np.asarray(tr.t), np.asarray(tr.position)
        inside = (t >= ts[0]) & (t <= ts[-1])
        for k in range(3):
            out[inside, j, k] = np.interp(t[inside], ts, pos[:, k])
    return out


def check(p: Planned, states: Mapping[str, VehicleState], dropped: set[str], r: Replan) -> None:
    """Every property a re-plan must have (see the module docstring of planner.replan)."""
    m, old = p.mission, {up.uav: up for up in p.plan.uavs}
    new = {up.uav: up for up in r.plan.uavs}
    now = max(s.time for s in states.values())
    served = set().union(*(s.served for s in states.values()))
    unserved = sorted({x for up in p.plan.uavs for x in up.tasks if x not in served})
    assert set(new) == set(old)
    for u in old:
        if u in dropped:
            assert new[u].tasks == [] and new[u].trajectory is None, f"{u} was dropped but still flies"
        elif u not in r.changed:
            assert new[u] == old[u], f"{u} did not change, so its plan must be identical"
    # no task lost, none held twice: held by a changed plan, an unchanged vehicle's remaining route, or reported
    held = [x for u in r.changed for x in new[u].tasks]
    held += [x for u in old if u not in r.changed and u not in dropped for x in states[u].remaining]
    reported = [str(x.task) for x in r.unplaceable]
    assert sorted(held + reported) == unserved
    assert all(x.reason for x in r.unplaceable)
    assert {str(x.task) for x in r.plan.unassigned} >= set(reported)
    for x, u in r.reassigned.items():
        assert x in new[u].tasks and x not in states[u].remaining
    fleet = {u.id: u for u in m.fleet}
    for u in r.changed:
        up, uav, s = new[u], fleet[u], states[u]
        assert not set(up.tasks) & served, f"{u} re-flies a served task"
        if up.trajectory is None:
            continue
        t, pos = np.asarray(up.trajectory.t), np.asarray(up.trajectory.position)
        assert t[0] >= now - 1e-9
        assert t[-1] - now <= s.endurance_left + 1e-6 and not up.over_budget, f"{u} over its endurance left"
        aloft = np.linalg.norm(np.asarray(s.position) - np.asarray(m.depot.position)) > 0.5
        if aloft:
            assert t[0] == pytest.approx(now) and np.allclose(pos[0], s.position, atol=1e-6)
        if up.legs and (up.legs[0].fallback or "").startswith("braking"):  # a moving vehicle: no velocity step
            assert np.allclose(up.trajectory.velocity[0], s.velocity, atol=1e-6)
        assert np.allclose(pos[-1], m.depot.position, atol=1e-6)
        for leg in up.legs:
            cert = certify(p.world, np.asarray(leg.raw_path), m.safety_margin, m.ceiling_of(uav))
            assert cert.ok, f"{u} leg {leg.from_}->{leg.to}: {cert.reason}"
        assert p.world.clearance(pos).min() >= m.safety_margin - 1e-6
        dt = np.diff(t)
        v = np.diff(pos, axis=0) / dt[:, None]
        assert np.linalg.norm(v, axis=1).max() <= uav.max_speed * (1 + 1e-6)
        assert v[:, 2].max() <= uav.max_climb_rate * (1 + 1e-6)
        assert -v[:, 2].min() <= uav.max_descent_rate * (1 + 1e-6)
    flying = [u for u in old if u not in dropped]
    grid = _positions(r.plan, flying, now + np.arange(0.0, 2000.0, 0.05))
    iu, ju = np.triu_indices(len(flying), 1)
    d = np.linalg.norm(grid[:, iu] - grid[:, ju], axis=2)
    closest = float(np.nanmin(d)) if np.isfinite(d).any() else np.inf
    assert closest >= m.planner.smoothing.min_separation - 1e-6


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(share=st.floats(0.05, 0.95), pick=st.integers(0, 3))
def test_dropout_at_any_time_keeps_every_property(city16: Planned, share: float, pick: int) -> None:
    """Any vehicle lost at any time: unserved tasks placed or reported, the rest untouched, limits kept."""
    states = city16.at(share)
    dropped = {city16.mission.fleet[pick].id}
    check(city16, states, dropped, replan(city16.mission, city16.plan, states, dropped, path_store=city16.store))


def test_busiest_vehicle_lost_mid_mission_is_reabsorbed(city16: Planned) -> None:
    """The vehicle with most work left is lost at 30 %: its tasks go to the others, no pair is re-planned."""
    states = city16.at(0.3)
    lost = city16.busiest(states)
    writes = city16.store.writes
    r = replan(city16.mission, city16.plan, states, {lost}, path_store=city16.store)
    check(city16, states, {lost}, r)
    assert set(r.reassigned) == set(states[lost].remaining) - {str(u.task) for u in r.unplaceable}
    assert r.reassigned and r.changed and lost not in r.changed
    assert city16.store.writes == writes, "the plan's store was warm: no task-to-task pair is planned again"
    assert {"stage1", "stage2", "stage3", "deconfliction", "total"} <= set(r.timings)


def test_replan_is_deterministic(demo: Planned) -> None:
    """The same inputs and seed give the same plan."""
    states = demo.at(0.35)
    lost = demo.busiest(states)
    a = replan(demo.mission, demo.plan, states, {lost}, path_store=demo.store)
    b = replan(demo.mission, demo.plan, states, {lost}, path_store=MemoryPathStore())
    check(demo, states, {lost}, a)
    assert a.plan.model_dump(exclude={"timings"}) == b.plan.model_dump(exclude={"timings"})
    assert (a.changed, a.reassigned, a.unplaceable) == (b.changed, b.reassigned, b.unplaceable)


def test_every_vehicle_lost_reports_every_unserved_task(demo: Planned) -> None:
    """With no vehicle left flying, every unserved task is reported unplaceable, with a reason."""
    states = demo.at(0.3)
    everyone = {u.id for u in demo.mission.fleet}
    r = replan(demo.mission, demo.plan, states, everyone, path_store=demo.store)
    check(demo, states, everyone, r)
    assert r.changed == () and r.reassigned == {}
    assert r.unplaceable and all("no vehicle" in u.reason for u in r.unplaceable)


def test_short_endurance_reports_tasks_it_cannot_cover(city16: Planned) -> None:
    """Survivors with barely the endurance for their own remaining flights cannot take the lost tasks:
    those are reported with an endurance reason, and no route breaks its endurance left."""
    states = city16.at(0.3)
    lost = city16.busiest(states)
    ends = {up.uav: up.trajectory.t[-1] if up.trajectory else 0.0 for up in city16.plan.uavs}
    now = max(s.time for s in states.values())
    tight = {u: replace(s, endurance_left=max(0.0, ends[u] - now) + 2.0) if u != lost else s
             for u, s in states.items()}
    r = replan(city16.mission, city16.plan, tight, {lost}, path_store=city16.store)
    check(city16, tight, {lost}, r)
    assert r.unplaceable
    assert all("endurance" in u.reason for u in r.unplaceable)


def test_vehicle_without_state_keeps_its_plan(city16: Planned) -> None:
    """A vehicle the caller gives no state for is neither re-planned nor given tasks."""
    states = city16.at(0.4)
    lost = city16.busiest(states)
    silent = next(u for u in states if u != lost and states[u].remaining)
    partial = {u: s for u, s in states.items() if u != silent}
    r = replan(city16.mission, city16.plan, partial, {lost}, path_store=city16.store)
    assert silent not in r.changed
    assert next(up for up in r.plan.uavs if up.uav == silent) == next(
        up for up in city16.plan.uavs if up.uav == silent)
    assert silent not in r.reassigned.values()


def test_change_cost_trades_changes_for_F(city16: Planned) -> None:
    """Charging nothing per changed vehicle never gives a worse stage-2 F than charging a lot."""
    states = city16.at(0.3)
    lost = city16.busiest(states)
    free = replan(city16.mission, city16.plan, states, {lost}, path_store=city16.store,
                  options=ReplanOptions(change_cost=0.0))
    frugal = replan(city16.mission, city16.plan, states, {lost}, path_store=city16.store,
                    options=ReplanOptions(change_cost=1e6))
    check(city16, states, {lost}, free)
    check(city16, states, {lost}, frugal)
    if len(free.unplaceable) == len(frugal.unplaceable):
        assert free.plan.objective.F <= frugal.plan.objective.F + 1e-6
        assert len(frugal.changed) <= len(free.changed)


def test_unknown_vehicle_is_named(demo: Planned) -> None:
    """A state or a dropped id that is not in the fleet is an error naming it."""
    states: dict[str, Any] = dict(demo.at(0.3))
    with pytest.raises(ValueError, match="ghost"):
        replan(demo.mission, demo.plan, states, {"ghost"})


def test_state_from_plan_splits_served_and_remaining(city16: Planned) -> None:
    """The plan's state at time t: served tasks are those left before t, the rest remain in order."""
    up = next(u for u in city16.plan.uavs if len(u.tasks) >= 2)
    s0 = state_from_plan(city16.mission, up, 0.0)
    assert s0.served == frozenset() and list(s0.remaining) == up.tasks
    end = state_from_plan(city16.mission, up, up.trajectory.t[-1] + 1.0 if up.trajectory else 1e6)
    assert end.served == frozenset(up.tasks) and end.remaining == ()
    assert np.allclose(end.position, city16.mission.depot.position)


def test_moving_vehicle_brakes_into_its_new_flight(city16: Planned) -> None:
    """A vehicle re-planned mid-leg starts its new trajectory at its own position and velocity (a straight
    stop within its acceleration limit), so nothing jumps at the splice. (uav03 lost at 35 %, every
    vehicle free to change: uav02 is caught mid-leg and re-planned.)"""
    states = city16.at(0.35)
    r = replan(city16.mission, city16.plan, states, {"uav03"}, path_store=city16.store,
               options=ReplanOptions(change_cost=0.0))
    check(city16, states, {"uav03"}, r)
    assert "uav02" in r.changed
    up = next(u for u in r.plan.uavs if u.uav == "uav02")
    assert up.trajectory is not None and (up.legs[0].fallback or "").startswith("braking")
    s = states["uav02"]
    assert np.linalg.norm(s.velocity) > 1.0
    assert np.allclose(up.trajectory.velocity[0], s.velocity) and np.allclose(up.trajectory.position[0], s.position)
    t = np.asarray(up.trajectory.t[:20])
    v = np.asarray(up.trajectory.velocity[:20])
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.diff(t)
    assert acc.max() <= city16.mission.fleet[1].max_accel * (1 + 1e-6)


def _closest_over_offsets(plan: Plan, changed: Sequence[str], others: Sequence[str], now: float,
                          offsets: Sequence[float], shift: Mapping[str, float]) -> float:
    """Closest approach of each changed flight to each other flight run ``offset`` + ``shift`` seconds late."""
    t = now + np.arange(0.0, 2000.0, 0.05)
    own = _positions(plan, changed, t)
    best = np.inf
    for off in offsets:
        for u in others:
            other = _positions(plan, [u], t - off - shift.get(u, 0.0))[:, 0]
            d = np.linalg.norm(own - other[:, None, :], axis=2)
            if np.isfinite(d).any():
                best = min(best, float(np.nanmin(d)))
    return best


def test_timing_tolerance_keeps_the_separation_off_the_clock(city16: Planned) -> None:
    """uav01 lost at 25 %, every vehicle free to change: without a tolerance a changed flight passes 1.7 m from
    an unchanged one run a few seconds off its clock (measured); with a 6 s tolerance every changed flight keeps
    the separation from every other run up to 6 s early or late, and the re-plan has every property."""
    states = city16.at(0.25)
    now = max(s.time for s in states.values())
    sep = city16.mission.planner.smoothing.min_separation
    offsets = np.arange(-6.0, 6.01, 0.5)
    closest = {}
    for tol in (0.0, 6.0):
        r = replan(city16.mission, city16.plan, states, {"uav01"}, path_store=city16.store,
                   options=ReplanOptions(change_cost=0.0, timing_tolerance=tol))
        check(city16, states, {"uav01"}, r)
        others = [u.uav for u in r.plan.uavs if u.uav not in r.changed and u.uav != "uav01"]
        closest[tol] = min(_closest_over_offsets(r.plan, r.changed, others, now, offsets, {}),
                           _closest_between_changed(r.plan, r.changed, now, offsets))
    assert closest[0.0] < sep, closest  # the case is one where timing error matters
    assert closest[6.0] >= sep - 1e-6, closest


def _closest_between_changed(plan: Plan, changed: Sequence[str], now: float, offsets: Sequence[float]) -> float:
    """Closest approach of two changed flights, one of them run ``offset`` seconds late."""
    return min([_closest_over_offsets(plan, [a], [b], now, offsets, {}) for a in changed for b in changed if a < b],
               default=np.inf)


def test_a_vehicle_late_on_its_plan_is_deconflicted_where_it_is(city16: Planned) -> None:
    """Every vehicle 15 s behind its plan when uav02 is lost at 30 %: given where each is on its plan
    (``plan_time``), the changed flights keep the separation from the unchanged one flying the rest of its plan
    15 s late; taken at the plan's clock they pass 11.8 m from it (measured)."""
    now = 0.3 * city16.plan.objective.makespan
    late = 15.0
    states = states_at(city16.mission, city16.plan, now)
    sep = city16.mission.planner.smoothing.min_separation
    closest = {}
    for known in (False, True):
        moved = {up.uav: replace(state_from_plan(city16.mission, up, now - late), time=now,
                                 plan_time=now - late if known else None)
                 for up in city16.plan.uavs if up.uav != "uav02"}
        moved["uav02"] = states["uav02"]
        r = replan(city16.mission, city16.plan, moved, {"uav02"}, path_store=city16.store,
                   options=ReplanOptions(change_cost=0.0))
        assert r.changed
        others = [u.uav for u in r.plan.uavs if u.uav not in r.changed and u.uav != "uav02"]
        closest[known] = _closest_over_offsets(r.plan, r.changed, others, now, [0.0], dict.fromkeys(others, late))
    assert closest[False] < sep, closest  # the case is one where the delay matters
    assert closest[True] >= sep - 1e-6, closest
