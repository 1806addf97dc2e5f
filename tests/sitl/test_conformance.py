"""The conformance script live against the real SITLs (marker ``sitl``): the recordings still hold.

The same exchanges as ``tests/sitl_mocks/test_conformance.py`` (where the mocks are checked against
the recorded transcripts in every run) played against a SITL started by ``sitl_mocks.sitl``, and
compared field by field with ``tests/data/conformance/<autopilot>.json``. A difference means the
recording went stale (a new build) or the autopilot is not deterministic there: re-record with
``python -m tests.sitl_mocks.record <autopilot>`` and look at what changed. The boot section is not
compared: the harness hands the vehicle over once it has a GPS fix and a home.
"""

from __future__ import annotations

from typing import Any

from sitl_mocks.sitl import Autopilot
from tests.sitl.conftest import FleetFactory
from tests.sitl_mocks.conformance import Script, Station, run
from tests.sitl_mocks.test_conformance import differences, transcript

SECTIONS = ("protocol", "params", "modes", "flight")


def test_the_real_autopilot_answers_like_its_recording(autopilot: Autopilot, sitl_fleet: FleetFactory) -> None:
    real: dict[str, Any] = transcript(autopilot)
    # issue-13's SITL instances and ports (TEAM.md ranges), one vehicle at the recording's home
    fleet = sitl_fleet(autopilot, 1, home=tuple(real["home"]), first_instance=20, base_port=14840,
                       speedup=float(real["speedup"]))
    port = int(fleet.urls[0].rsplit(":", 1)[1])
    st = Station(listen_port=port, speedup=float(real["speedup"]))
    try:
        while st.heartbeat is None:
            st.recv(set(), 0.1)
        live = run(Script(st, autopilot, tuple(real["home"])), ready_timeout=60.0)  # type: ignore[arg-type]
    finally:
        st.close()
    diffs = [d for s in SECTIONS for d in differences(real[s], live[s], s)]
    assert not diffs, f"{autopilot} SITL differs from its recording ({real['version']}):\n" + "\n".join(diffs)
