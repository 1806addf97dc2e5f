"""Read-back rules: normalisation is idempotent and a real difference is always reported."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from gcs.mavlink.items import MissionItem, compare_plans, normalise, on_wire, same_item

items = st.builds(
    MissionItem,
    seq=st.integers(0, 999),
    frame=st.sampled_from([0, 2, 3, 5, 6]),
    command=st.sampled_from([16, 20, 21, 22, 82, 178, 5001, 5002, 5004, 5100]),
    autocontinue=st.integers(0, 1),
    param1=st.floats(0, 100, allow_nan=False),
    param2=st.floats(-5, 50, allow_nan=False),
    param3=st.floats(-5, 5, allow_nan=False),
    param4=st.one_of(st.just(math.nan), st.floats(-180, 180)),
    x=st.integers(-900_000_000, 900_000_000),
    y=st.integers(-1_800_000_000, 1_800_000_000),
    z=st.floats(-100, 5000, allow_nan=False),
    mission_type=st.sampled_from([0, 1, 2]),
)


@given(items, st.sampled_from(["px4", "ardupilot"]))
def test_normalise_is_idempotent(item: MissionItem, autopilot: str) -> None:
    once = normalise(item, autopilot)  # type: ignore[arg-type]
    assert same_item(once, normalise(once, autopilot), autopilot) is None  # type: ignore[arg-type]


@given(items, st.sampled_from(["px4", "ardupilot"]))
def test_wire_rounding_is_not_a_difference(item: MissionItem, autopilot: str) -> None:
    assert same_item(item, on_wire(item), autopilot) is None  # type: ignore[arg-type]


@given(items, st.sampled_from(["px4", "ardupilot"]), st.sampled_from(["x", "y", "command", "seq"]))
def test_a_moved_or_changed_item_is_reported(item: MissionItem, autopilot: str, field: str) -> None:
    changed = MissionItem(**{**item.__dict__, field: getattr(item, field) + 1})
    assert same_item(item, changed, autopilot) is not None  # type: ignore[arg-type]


def test_ardupilot_rules_match_what_a_real_arducopter_returns() -> None:
    sent = MissionItem(seq=3, frame=6, command=16, param1=5, param2=2.0, param3=0, param4=math.nan,
                       x=473977420, y=85455940, z=25.123)
    back = MissionItem(seq=3, frame=3, command=16, param1=5, param2=0, param3=0, param4=0,
                       x=473977420, y=85455940, z=25.12)
    assert same_item(sent, back, "ardupilot") is None
    assert same_item(sent, back, "px4") is not None  # PX4 keeps frames and params as sent
    fence = MissionItem(seq=0, frame=5, command=5001, param1=4, x=1, y=2, mission_type=1)
    assert same_item(fence, MissionItem(seq=0, frame=0, command=5001, autocontinue=0, param1=4, x=1, y=2,
                                        mission_type=1), "ardupilot") is None


def test_compare_plans_skips_ardupilot_home_and_counts_items() -> None:
    wp = [MissionItem(seq=k, frame=6, command=16, x=k, y=k, z=10) for k in range(3)]
    home = MissionItem(seq=0, frame=0, command=16, x=99, y=99, z=488)
    assert compare_plans(wp, [home, *wp[1:]], "ardupilot") is None
    assert compare_plans(wp, [home, *wp[1:]], "px4") is not None
    assert "holds 2 items" in (compare_plans(wp, wp[:2], "px4") or "")
