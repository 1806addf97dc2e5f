"""The two link quirks of ``tests.sitl_mocks.quirks`` on the mock, against what the real SITLs answered."""

from __future__ import annotations

import socket
from typing import Any

import pytest

from sitl_mocks.wire import UdpPort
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


@pytest.mark.parametrize("keep_first", [True, False])
def test_a_udp_vehicle_port_keeps_its_first_partner_only_when_asked(keep_first: bool) -> None:
    """The fleets' default answers whoever wrote last (the GCS's tests reconnect from new ports); with
    ``keep_first`` a second station is ignored, as on the real SITLs above."""
    port = UdpPort(listen=0, keep_first=keep_first)
    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (a, b):
            s.bind(("127.0.0.1", 0))
            s.sendto(b"x", ("127.0.0.1", port.local_port))
            port.read(1.0)
        assert port.peer == (a if keep_first else b).getsockname()
    finally:
        port.close()
        a.close()
        b.close()
