"""The mocks against the real autopilots: the same scripted exchanges, compared field by field.

``tests/data/conformance/<autopilot>.json`` holds what a real SITL answered (recorded by
``python -m tests.sitl_mocks.record ardupilot|px4``, with the autopilot's version). The default run
plays the script against the mock personality and compares it with the recording; under the ``sitl``
marker (``make test-sitl``, ``tests/sitl/test_conformance.py``) the same script runs live against the
real SITLs and is compared with the same recordings, so a recording that went stale is caught too.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl_mocks.vehicle import MockVehicle, Personality
from sitl_mocks.wire import UdpPort
from tests.sitl_mocks.conformance import Script, Station, run

DATA = Path(__file__).resolve().parents[1] / "data" / "conformance"
SPEEDUP = 5.0  # as recorded: the script's wall-clock waits then span the same simulated time
# boot and position-estimate times (simulated s) like the SITLs' at this speed-up: ArduCopter says "System
# not initialised" a second after its first heartbeat and has a home ~15 s in; PX4 SIH has one within ~10 s
TIMES = {"ardupilot": {"boot_time": 12.0, "ready_time": 15.0}, "px4": {"boot_time": 0.5, "ready_time": 8.0}}

# What cannot agree between two vehicles however faithful the mock, and why; every other field must.
TOLERANCES = {
    # home altitude: ArduCopter SITL's home sits 0.1 m above --home (its simulated ground); the mock's is exact
    "z": 0.15,
}


def transcript(autopilot: Personality) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((DATA / f"{autopilot}.json").read_text())
    return data


def differences(want: Any, got: Any, path: str = "") -> Iterator[str]:
    """Every field where ``got`` differs from ``want`` (keys starting with '_' are notes, not compared)."""
    if isinstance(want, dict) and isinstance(got, dict):
        for key in sorted(set(want) | set(got)):
            if key.startswith("_"):
                continue
            if key not in got:
                yield f"{path}.{key}: missing (recorded: {want[key]!r})"
            elif key not in want:
                yield f"{path}.{key}: not in the recording (got: {got[key]!r})"
            else:
                yield from differences(want[key], got[key], f"{path}.{key}")
    elif isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            yield f"{path}: {len(got)} entries, recorded {len(want)}: got {got!r}, recorded {want!r}"
            return
        for k, (a, b) in enumerate(zip(want, got, strict=True)):
            yield from differences(a, b, f"{path}[{k}]")
    elif isinstance(want, float) or isinstance(got, float):
        if not isinstance(want, int | float) or not isinstance(got, int | float):
            yield f"{path}: got {got!r}, recorded {want!r}"
            return
        tol = TOLERANCES.get(path.rsplit(".", 1)[-1], 0.0)
        if not math.isclose(float(want), float(got), rel_tol=1e-6, abs_tol=max(tol, 1e-6)):
            yield f"{path}: got {got!r}, recorded {want!r}"
    elif want != got:
        yield f"{path}: got {got!r}, recorded {want!r}"


def play(autopilot: Personality, vehicle_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """The script against a fresh mock of ``autopilot`` (sending to the station, like a SITL does)."""
    real = transcript(autopilot)
    st = Station(listen_port=0, speedup=SPEEDUP)
    port = UdpPort(listen=0, target=("127.0.0.1", st.sock.getsockname()[1]))
    vehicle = MockVehicle(port, 1, autopilot, home=tuple(real["home"]), speedup=SPEEDUP,  # type: ignore[arg-type]
                          **{**TIMES[autopilot], **(vehicle_kwargs or {})})
    vehicle.start()
    try:
        while st.heartbeat is None:
            st.recv(set(), 0.1)
        return run(Script(st, autopilot, tuple(real["home"])), ready_timeout=30.0)  # type: ignore[arg-type]
    finally:
        vehicle.stop()
        st.close()


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def played(request: pytest.FixtureRequest) -> tuple[Personality, dict[str, Any]]:
    autopilot: Personality = request.param
    return autopilot, play(autopilot)


@pytest.mark.parametrize("section", ["boot", "protocol", "params", "modes", "flight"])
def test_mock_answers_like_the_real_autopilot(played: tuple[Personality, dict[str, Any]], section: str) -> None:
    autopilot, got = played
    real = transcript(autopilot)
    diffs = list(differences(real[section], got[section], section))
    assert not diffs, f"{autopilot} mock differs from {real['version']}:\n" + "\n".join(diffs)


def test_the_recordings_say_what_they_were_recorded_on() -> None:
    for autopilot, version in (("ardupilot", "ArduCopter 4.7.0-dev"), ("px4", "PX4 v1.16.0")):
        real = transcript(autopilot)  # type: ignore[arg-type]
        assert real["version"].startswith(version) and real["autopilot"] == autopilot
        assert set(real) >= {"boot", "protocol", "params", "modes", "flight"}


def test_a_mock_with_the_old_nav_land_read_back_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison can fail: the old ArduPilot mock (NAV_LAND param4 kept as sent) is caught."""
    import sitl_mocks.items as items

    monkeypatch.setitem(items.ARDUCOPTER_MISSION_RULES, items.NAV_LAND,
                        (items.whole16, items.zero, items.zero, items.keep))
    got = play("ardupilot")
    diffs = list(differences(transcript("ardupilot")["protocol"], got["protocol"], "protocol"))
    assert any("params[3]" in d and "download_mission" in d for d in diffs), diffs


def test_differences_names_the_field() -> None:
    assert list(differences({"a": [{"x": 1}]}, {"a": [{"x": 2}]})) == [".a[0].x: got 2, recorded 1"]
    assert list(differences({"a": 1.0, "_note": 3}, {"a": 1.0})) == []
    assert list(differences({"z": 488.1}, {"z": 488.0})) == []  # the home altitude tolerance
    assert list(differences({"x": 488.1}, {"x": 488.0})) != []
