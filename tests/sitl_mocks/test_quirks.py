"""The two link quirks of ``tests.sitl_mocks.quirks`` on the mock, against what the real SITLs answered."""

from __future__ import annotations

from typing import Any

import pytest

from tests.sitl_mocks.quirks import probe

# python -m tests.sitl_mocks.quirks ardupilot|px4 on 2026-12-17 13:23 UTC (ArduCopter 4.7.0-dev git
# 2598e9d4b2e7, PX4 v1.16.0 SIH 10040, 5x): an upload of 6 waypoints over 6 others, abandoned after 3 items
REAL: dict[str, dict[str, Any]] = {
    "ardupilot": {"abandoned_upload": {"answered": [0, 1, 2, 3], "acks": [15],  # CANCELLED at its timeout
                                       "held": ["old", "new", "new", "new", "old", "old", "old"]},  # mixed
                  "second_peer": {"second_station_answered": False, "first_station_still_served": True}},
    "px4": {"abandoned_upload": {"answered": [0, 1, 2], "acks": [], "held": ["old"] * 6},  # the old plan
            "second_peer": {"second_station_answered": False, "first_station_still_served": True}},
}


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_mock_answers_an_abandoned_upload_and_a_second_station_like_the_real_sitl(autopilot: str) -> None:
    assert probe(autopilot, mock=True) == {"autopilot": autopilot, "version": "mock", **REAL[autopilot]}


def test_without_keep_first_the_mock_answers_any_station_which_the_real_ones_do_not() -> None:
    """The fleets' default (the GCS's tests reconnect from new ports): the difference stays visible."""
    got = probe("px4", mock=True, keep_first_peer=False)["second_peer"]
    assert got["second_station_answered"] and got != REAL["px4"]["second_peer"]
