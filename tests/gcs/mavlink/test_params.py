"""The fence ceiling written as a parameter: PARAM_SET confirmed by PARAM_VALUE, retries, refusals, MAVSDK."""

from __future__ import annotations

import pytest

from gcs.mavlink.protocol import (
    PARAM_TYPE_INT8,
    PARAM_TYPE_INT32,
    PARAM_TYPE_REAL32,
    FailureKind,
    LinkTiming,
    MissionClient,
    MissionProtocolError,
    decode_param,
    encode_param,
    float32,
)
from gcs.mavlink.upload import UploadOptions, UploadState, VehicleProgress, upload_fleet
from planner.model import Mission, Plan
from sitl_mocks.faults import Faults
from sitl_mocks.fleet import MockFleet
from sitl_mocks.vehicle import MockVehicle, Personality
from tests.support.links import memory_vehicle, vehicle_links

FAST = LinkTiming(timeout=0.3, item_timeout=0.05, retries=5)


def _client(personality: Personality, faults: Faults | None = None,
            timing: LinkTiming = FAST) -> tuple[MissionClient, MockVehicle]:
    gcs, vehicle = memory_vehicle(personality, 1, boot_time=0.0, faults=faults)
    vehicle.start()
    client = MissionClient(gcs, 1, timing=timing)
    client.wait_heartbeat(5.0)
    return client, vehicle


@pytest.mark.parametrize(("value", "ptype", "bytewise"), [
    (123.456, PARAM_TYPE_REAL32, False), (-7, PARAM_TYPE_INT8, False), (5, PARAM_TYPE_INT8, True),
    (100_000, PARAM_TYPE_INT32, True), (-3, PARAM_TYPE_INT32, True)])
def test_param_encoding_round_trips(value: float, ptype: int, bytewise: bool) -> None:
    want = float32(value) if ptype == PARAM_TYPE_REAL32 else float(value)
    assert decode_param(float32(encode_param(value, ptype, bytewise)), ptype, bytewise) == want
    if bytewise and value > 0:  # PX4 copies the bits: the float field is not the number
        assert encode_param(value, ptype, bytewise) != float(value)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_set_param_is_confirmed_with_float32_rounding(personality: Personality) -> None:
    name = "GF_MAX_VER_DIST" if personality == "px4" else "FENCE_ALT_MAX"
    client, vehicle = _client(personality)
    try:
        got = client.set_param(name, 123.456)  # not a float32: the confirmation is compared as one
        assert got == float32(123.456) != 123.456
        assert vehicle.param(name) == float32(123.456)
        assert client.read_param(name)[0] == float32(123.456)
    finally:
        vehicle.stop()


def test_integer_parameters_per_stack_encoding() -> None:
    client, vehicle = _client("px4")
    try:  # PX4: bit-copied INT32
        assert client.set_param("GF_ACTION", 3, PARAM_TYPE_INT32, bytewise=True) == 3.0
        assert vehicle.param("GF_ACTION") == 3.0
    finally:
        vehicle.stop()
    client, vehicle = _client("ardupilot")
    try:  # ArduPilot: cast INT8
        assert client.set_param("FENCE_TYPE", 5, PARAM_TYPE_INT8) == 5.0
        assert vehicle.param("FENCE_TYPE") == 5.0
    finally:
        vehicle.stop()


def test_lost_param_value_is_retried() -> None:
    client, vehicle = _client("px4", Faults(param_value_drop=2))
    try:
        assert client.set_param("GF_MAX_VER_DIST", 120.0) == 120.0
        swallowed = [e for _, e in vehicle.events if "swallowed" in e]
        assert len(swallowed) == 2  # two answers lost, the third PARAM_SET confirmed
    finally:
        vehicle.stop()


def test_no_answer_at_all_is_a_timeout() -> None:
    client, vehicle = _client("px4", Faults(param_value_drop=100), LinkTiming(timeout=0.1, retries=3))
    try:
        with pytest.raises(MissionProtocolError) as err:
            client.set_param("GF_MAX_VER_DIST", 120.0)
        assert err.value.kind is FailureKind.TIMEOUT and "no PARAM_VALUE for GF_MAX_VER_DIST" in str(err.value)
        assert len([e for _, e in vehicle.events if "swallowed" in e]) == 4  # 1 + 3 retries
    finally:
        vehicle.stop()


def test_a_different_answer_is_a_refusal() -> None:
    client, vehicle = _client("px4", Faults(param_refuse=frozenset({"GF_MAX_VER_DIST"})))
    try:
        with pytest.raises(MissionProtocolError) as err:
            client.set_param("GF_MAX_VER_DIST", 120.0)
        assert err.value.kind is FailureKind.REFUSED
        assert "kept GF_MAX_VER_DIST = 0 instead of 120" in str(err.value)
        assert vehicle.param("GF_MAX_VER_DIST") == 0.0
    finally:
        vehicle.stop()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_upload_writes_and_confirms_the_ceiling(plan: Plan, mission: Mission, home: tuple[float, float, float],
                                                autopilot: Personality) -> None:
    top = mission.bounds.max[2] - mission.depot.position[2]
    phases: list[VehicleProgress] = []
    with MockFleet(1, autopilot, home=home, faults=Faults(param_value_drop=1)) as fleet:
        vehicle = fleet.vehicles[0]
        if autopilot == "ardupilot":
            vehicle.param_values["FENCE_TYPE"] = 4.0  # polygon only: the altitude bit must be turned on
        r = upload_fleet(plan, mission, vehicle_links(fleet, ["uav1"]), progress=lambda _, p: phases.append(p))["uav1"]
        assert r.state is UploadState.VERIFIED, r.error
        assert r.ceiling_verified and r.ceiling_error is None
        name = "GF_MAX_VER_DIST" if autopilot == "px4" else "FENCE_ALT_MAX"
        assert r.ceiling == (name, top)
        assert vehicle.param(name) == float32(top)
        if autopilot == "ardupilot":
            assert vehicle.param("FENCE_TYPE") == 5.0
            assert any("FENCE_ENABLE is 0" in n for n in r.notes)
    names = [p.phase for p in phases]
    assert names.index("fence verify") < names.index("ceiling") < names.index("rally upload")


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_refused_ceiling_is_not_verified(plan: Plan, mission: Mission, home: tuple[float, float, float],
                                         backend: str) -> None:
    if backend == "mavsdk":
        pytest.importorskip("mavsdk")
    faults = Faults(param_refuse=frozenset({"GF_MAX_VER_DIST"}))
    with MockFleet(1, "px4", home=home, faults=faults) as fleet:
        links = vehicle_links(fleet, ["uav1"], timing=FAST, backend=backend)  # type: ignore[arg-type]
        r = upload_fleet(plan, mission, links)["uav1"]
        assert r.state is UploadState.FAILED and not r.ok
        assert not r.ceiling_verified and r.ceiling_error is not None and "GF_MAX_VER_DIST" in r.ceiling_error
        assert r.error == r.ceiling_error
        # mission, fence and rally still went up and verified: only the ceiling is missing
        assert r.items_verified == r.items_sent == r.mission_items + r.fence_items + r.rally_items
        assert fleet.vehicles[0].param("GF_MAX_VER_DIST") == 0.0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_backend_writes_the_ceiling(plan: Plan, mission: Mission, home: tuple[float, float, float],
                                           autopilot: Personality) -> None:
    pytest.importorskip("mavsdk")
    with MockFleet(1, autopilot, home=home) as fleet:
        vehicle = fleet.vehicles[0]
        if autopilot == "ardupilot":
            vehicle.param_values["FENCE_TYPE"] = 2.0
        r = upload_fleet(plan, mission, vehicle_links(fleet, ["uav1"], backend="mavsdk"))["uav1"]
        assert r.state is UploadState.VERIFIED, r.error
        assert r.ceiling_verified and r.ceiling is not None
        assert vehicle.param(r.ceiling[0]) == float32(r.ceiling[1])
        if autopilot == "ardupilot":
            assert vehicle.param("FENCE_TYPE") == 3.0  # MAVSDK's ArduPilot integer encoding


def test_ceiling_can_be_left_out(plan: Plan, mission: Mission, home: tuple[float, float, float]) -> None:
    with MockFleet(1, "px4", home=home) as fleet:
        r = upload_fleet(plan, mission, vehicle_links(fleet, ["uav1"]), UploadOptions(ceiling=False))["uav1"]
        assert r.ok and not r.ceiling_verified and r.ceiling_error is None
        assert fleet.vehicles[0].param("GF_MAX_VER_DIST") == 0.0
