"""TrajectoryFlight on the mock fleet: its phases, the operator's abort and a splice onto a new trajectory."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from gcs.mavlink.fly import (
    FlightSample,
    Phase,
    TrajectoryFlight,
    TrajectoryOptions,
    _Track,
    connect,
    offboard_loss_time,
    set_navigation,
)
from planner.model import Mission, Plan, Trajectory
from sitl_mocks.faults import Faults
from sitl_mocks.fleet import MockFleet
from tests.support.links import vehicle_links
from tests.support.plans import example_mission, home_of
from tests.support.tracking import short_plan

SPEEDUP = 4.0


@pytest.fixture(scope="module")
def short() -> tuple[Mission, Plan]:
    mission, plan = short_plan(example_mission())
    return mission, Plan.model_validate({**plan.model_dump(by_alias=True), "uavs": [
        plan.uavs[0].model_dump(by_alias=True)]})  # uav1 alone: depot -> near-east -> depot


def _lifted(traj: Trajectory, at: float, rise: float, over: float) -> Trajectory:
    """``traj`` from ``at`` on raised smoothly by ``rise`` metres over ``over`` seconds (same clock)."""
    t = np.asarray(traj.t)
    s = np.clip((t - at) / over, 0.0, 1.0)
    dz = rise * (3 * s**2 - 2 * s**3)
    vz = np.where((t > at) & (t < at + over), rise * (6 * s - 6 * s**2) / over, 0.0)
    p = np.asarray(traj.position).copy()
    v = np.asarray(traj.velocity).copy()
    p[:, 2] += dz
    v[:, 2] += vz
    return Trajectory(t=list(t), position=[tuple(q) for q in p], velocity=[tuple(q) for q in v])


def test_a_flight_goes_through_its_phases_and_reports_samples(short: tuple[Mission, Plan]) -> None:
    mission, plan = short
    phases: list[Phase] = []
    samples: list[FlightSample] = []
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission)) as fleet:
        flight = TrajectoryFlight(plan, mission, vehicle_links(fleet, ["uav1"]), TrajectoryOptions(time_scale=SPEEDUP),
                                  on_sample=samples.append, on_phase=lambda uav, ph: phases.append(ph))
        result = flight.run()
    r = result["uav1"]
    assert result.completed and result.landed and r.phase is Phase.LANDED, r
    assert phases == [Phase.CONNECTING, Phase.ARMING, Phase.TAKING_OFF, Phase.TRACKING, Phase.LANDING, Phase.LANDED]
    assert [p for p, _ in r.phases] == phases
    assert result.start is not None and r.start == result.start
    assert len(samples) > 50 and all(s.uav == "uav1" for s in samples)
    airborne = [s for s in samples if 0.0 < s.tau < plan.uavs[0].trajectory.t[-1]]  # type: ignore[union-attr]
    # the vehicle's own position next to the plan's at that moment (tracking itself: tests/sitl_mocks/test_flight.py)
    assert float(np.median([s.error for s in airborne])) < 1.5
    with pytest.raises(RuntimeError):
        flight.run()


def test_px4s_offboard_loss_is_set_past_the_watchdog_confirmed_and_put_back(short: tuple[Mission, Plan]) -> None:
    mission, plan = short
    options = TrajectoryOptions(time_scale=SPEEDUP, stream_timeout=2.0)
    want = offboard_loss_time(options)
    assert want == 2.0 + SPEEDUP  # the watchdog's 2 s, then a wall second at 4x
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission)) as fleet:
        vehicle = fleet.vehicles[0]
        before = vehicle.param("COM_OF_LOSS_T")  # PX4's SITL start: the speed factor x 1 s
        assert before == SPEEDUP
        r = TrajectoryFlight(plan, mission, vehicle_links(fleet, ["uav1"]), options).run()["uav1"]
        events = list(vehicle.events)
        assert vehicle.param("COM_OF_LOSS_T") == before
    assert r.completed and r.landed, r
    when = {e: t for t, e in reversed(events)}  # the first time of each
    assert when[f"param COM_OF_LOSS_T = {want:g}"] < when["armed"] < when["mode offboard"]
    assert f"param COM_OF_LOSS_T = {before:g}" in [e for t, e in events if t > when["mode offboard"]]
    assert any(n.startswith(f"COM_OF_LOSS_T {before:g} -> {want:g} s") for n in r.notes), r.notes
    assert f"COM_OF_LOSS_T restored to {before:g} s" in r.notes


def test_a_px4_that_keeps_its_offboard_loss_time_is_not_flown(short: tuple[Mission, Plan]) -> None:
    mission, plan = short
    faults = Faults(param_refuse=frozenset({"COM_OF_LOSS_T"}))
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission), faults=faults) as fleet:
        r = TrajectoryFlight(plan, mission, vehicle_links(fleet, ["uav1"]), TrajectoryOptions(time_scale=SPEEDUP)
                             ).run()["uav1"]
        assert not fleet.vehicles[0].armed and "armed" not in [e for _, e in fleet.vehicles[0].events]
    assert r.phase is Phase.FAILED and r.error is not None and "COM_OF_LOSS_T" in r.error, r


def test_navigation_parameters_are_confirmed_through_lost_answers(short: tuple[Mission, Plan]) -> None:
    """A lossy link swallows answers: each parameter is re-sent until confirmed (it once gave up after one retry)."""
    mission, _ = short
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission), faults=Faults(param_value_drop=3)) as fleet:
        client = connect(vehicle_links(fleet, ["uav1"])["uav1"])
        try:
            done = set_navigation(client, mission, "uav1", "px4")
        finally:
            client.transport.close()
        swallowed = [e for _, e in fleet.vehicles[0].events if e.endswith("swallowed")]
    assert len(swallowed) == 3
    assert done and all(" = " in d for d in done), done


def test_abort_lands_the_vehicle_where_it_is(short: tuple[Mission, Plan]) -> None:
    mission, plan = short
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission)) as fleet:
        tracking = threading.Event()
        flight = TrajectoryFlight(plan, mission, vehicle_links(fleet, ["uav1"]), TrajectoryOptions(time_scale=SPEEDUP),
                                  on_phase=lambda uav, ph: ph is Phase.TRACKING and tracking.set())
        runner = threading.Thread(target=flight.run)
        runner.start()
        assert tracking.wait(30.0)
        time.sleep(3.0 / SPEEDUP)
        with pytest.raises(ValueError, match="uavs"):
            flight.abort({"nobody"})
        flight.abort({"uav1"}, action="land")
        runner.join(30.0)
        assert not runner.is_alive()
        r = flight.result["uav1"]
        assert r.phase is Phase.ABORTED and not r.completed, r
        assert r.watchdog == ["aborted by the operator", "switched to land"]
        assert fleet.vehicles[0].mode == "land"


def test_abort_before_the_start_leaves_the_vehicle_on_the_ground(short: tuple[Mission, Plan]) -> None:
    mission, plan = short
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission)) as fleet:
        flight = TrajectoryFlight(plan, mission, vehicle_links(fleet, ["uav1"]), TrajectoryOptions(time_scale=SPEEDUP),
                                  on_phase=lambda uav, ph: ph is Phase.CONNECTING and flight.abort())
        r = flight.run()["uav1"]
        assert r.phase is Phase.ABORTED and r.watchdog == ["aborted by the operator"], r
        assert not fleet.vehicles[0].armed


def test_splice_flies_the_new_trajectory_from_its_moment_on(short: tuple[Mission, Plan]) -> None:
    mission, plan = short
    old = plan.uavs[0].trajectory
    assert old is not None
    at = 6.0  # on the way out to the task
    new = _lifted(old, at, rise=4.0, over=3.0)
    samples: list[FlightSample] = []
    with MockFleet(1, "px4", speedup=SPEEDUP, home=home_of(mission)) as fleet:
        flight = TrajectoryFlight(plan, mission, vehicle_links(fleet, ["uav1"]), TrajectoryOptions(time_scale=SPEEDUP),
                                  on_sample=samples.append,
                                  on_phase=lambda uav, ph: ph is Phase.TRACKING and flight.splice("uav1", new, at))
        result = flight.run()
    assert result.completed, result
    arrays = (np.asarray(old.t), np.asarray(old.position), np.asarray(old.velocity))
    later = [s for s in samples if at + 4.0 < s.tau < at + 8.0]
    assert later
    from gcs.mavlink.fly import sample

    for s in later:  # the vehicle flies the raised trajectory, 4 m above the old one
        assert s.error < 3.0, s  # (a loaded machine reads positions late)
        assert s.position[2] - sample(arrays, s.tau)[0][2] > 2.5, s


def test_splice_refuses_a_jump_or_a_moment_outside_the_trajectory(short: tuple[Mission, Plan]) -> None:
    _, plan = short
    old = plan.uavs[0].trajectory
    assert old is not None
    track = _Track(old)
    jumped = _lifted(old, 5.0, rise=4.0, over=0.01)
    with pytest.raises(ValueError, match="trajectory: starts"):
        track.splice(jumped, 6.0, tolerance=1.0)
    with pytest.raises(ValueError, match="at: "):
        track.splice(old, old.t[-1] + 5.0, tolerance=1.0)
    track.splice(_lifted(old, 6.0, 4.0, 3.0), 6.0, tolerance=1.0)
    assert track.at(20.0)[0][2] == pytest.approx(np.interp(20.0, old.t, np.asarray(old.position)[:, 2]) + 4.0)
    assert track.at(3.0)[0] == pytest.approx(np.asarray(old.position)[np.searchsorted(old.t, 3.0)], abs=1.0)


class _Delayed:
    """A transport whose vehicle runs at ``rate`` seconds per wall second and whose messages come late."""

    def __init__(self, rate: float, late: list[float]) -> None:
        self.rate, self.late, self.t0, self.k = rate, late, time.monotonic(), 0

    def recv(self, timeout: float) -> object | None:
        time.sleep(0.005)
        now = time.monotonic() - self.t0
        delay = self.late[self.k % len(self.late)]
        self.k += 1
        from gcs.mavlink.transport import mavlink2

        msg = mavlink2.MAVLink_global_position_int_message(int(max(now - delay, 0.0) * self.rate * 1000), 0, 0, 0,
                                                           0, 0, 0, 0, 0)
        msg._header = type("H", (), {"srcSystem": 1, "srcComponent": 1})()  # type: ignore[attr-defined]
        return msg

    def send(self, msg: object) -> None: ...

    def close(self) -> None: ...


def test_the_vehicle_clock_measures_a_slow_vehicle_and_late_messages() -> None:
    """A SITL at 3x where the GCS expects 5x, most of its messages read 0.1-0.3 s late: the clock says both
    (its rate, how late the messages came), and never runs behind the newest boot time it has seen."""
    from gcs.mavlink.fly import VehicleClock

    link = _Delayed(3.0, [0.0] + [0.1, 0.2, 0.3] * 5)
    clock = VehicleClock(link, 1, time_scale=5.0)  # type: ignore[arg-type]
    try:
        time.sleep(5.0)
        for _ in range(10):
            got = clock.now()
            assert got is not None and got >= (time.monotonic() - link.t0 - 0.4) * 3.0 - 0.2
            time.sleep(0.05)
        assert clock.rate == pytest.approx(3.0, rel=0.05)
        assert 0.2 < float(np.median(clock.lateness)) < 0.9  # 0.1-0.3 wall s late at 3x
        assert "rate 3.0" in clock.summary()
    finally:
        clock.close()
