"""Steps of a flight's re-plan on their own: the switch retried after a link failure (not after a refusal),
each task counted once whoever passes it again, a stale MISSION_CURRENT after a switch not read against the
new mission, and the fleet released on one clock (every unchanged vehicle as late as the latest)."""

from __future__ import annotations

from typing import Any

import pytest

from gcs.flights.runner import MissionFlight, VehicleFlight
from gcs.flights.settings import FlightSettings
from planner.replan import VehicleState


def _flight(**vehicles: VehicleFlight) -> Any:
    """A MissionFlight with only what these steps read (no links, no store)."""
    f: Any = object.__new__(MissionFlight)
    f.settings = FlightSettings(switch_attempts=3)
    f.vehicles = vehicles
    f.events = []
    f._event = lambda uav, kind, msg: f.events.append((uav, kind, msg))
    f._seq_guard = {}
    f.task_seq = {}
    return f


def test_a_switch_that_fails_on_the_link_is_tried_again_and_its_attempts_reported() -> None:
    f = _flight(uav1=VehicleFlight("uav1", "m1", "px4"))
    answers = iter(["failed: no answer to MISSION_REQUEST_LIST after 5 retries", MissionFlight.SWITCHED])
    f._switch = lambda uav, up: next(answers)
    assert f._switch_retried("uav1", None) == MissionFlight.SWITCHED
    assert [k for _, k, _ in f.events] == ["switch_retried"]
    f._switch = lambda uav, up: "failed: timed out"
    assert f._switch_retried("uav1", None) == "failed: timed out (after 3 attempts)"


def test_a_refused_switch_is_not_tried_again() -> None:
    f = _flight(uav1=VehicleFlight("uav1", "m1", "px4"))
    calls: list[str] = []
    f._switch = lambda uav, up: calls.append(uav) or "refused: too many items"
    assert f._switch_retried("uav1", None) == "refused: too many items"
    assert calls == ["uav1"]


def test_a_task_reached_by_one_vehicle_is_not_counted_again_for_another() -> None:
    a = VehicleFlight("uav1", "m1", "px4", tasks=["t1"], reached={"t1": 10.0})
    b = VehicleFlight("uav2", "m2", "px4", tasks=["t1", "t2"])
    f = _flight(uav1=a, uav2=b)
    assert not f._counted("uav2", b, "t1") and f._counted("uav2", b, "t2")
    assert any("already reached by uav1" in n for n in b.notes)


def test_the_old_missions_current_item_is_not_read_against_the_new_one() -> None:
    class St:
        mission_seq = 9  # the old mission's item, still reported right after the switch

    v = VehicleFlight("uav1", "m1", "px4", phase="airborne", tasks=["t1"])
    f = _flight(uav1=v)
    f.task_seq = {"uav1": {"t1": 4}}
    f._seq_guard = {"uav1": 2}  # the new mission's first waypoint
    f._progress("uav1", v, St(), 100.0)
    assert v.reached == {}
    St.mission_seq = 2  # the vehicle reports the new first item: from now on its progress counts
    f._progress("uav1", v, St(), 101.0)
    St.mission_seq = 5
    f._progress("uav1", v, St(), 120.0)
    assert v.reached == {"t1": 120.0}


@pytest.mark.parametrize("late", [(3.0, -2.0, 7.5), (0.0, 0.0, 0.0)])
def test_every_unchanged_vehicle_is_released_as_late_as_the_latest(late: tuple[float, ...]) -> None:
    f = _flight()
    states = {f"uav{k}": VehicleState(f"uav{k}", (0.0, 0.0, 10.0), 100.0, 300.0, frozenset(), (),
                                      plan_time=100.0 - d) for k, d in enumerate(late)}
    states["gone"] = VehicleState("gone", (0.0, 0.0, 10.0), 100.0, 300.0, frozenset(), (), plan_time=0.0)
    out = f._synchronised(states, {"gone"})
    assert out["gone"].hold == 0.0
    worst = max(late)
    for k, d in enumerate(late):
        st = out[f"uav{k}"]
        assert st.hold == pytest.approx(worst - d)
        assert st.time - st.plan_time + st.hold == pytest.approx(worst)  # all on one clock again
