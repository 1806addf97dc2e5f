"""The generated dialect: pinned definitions, reproducible output, wire compatibility, PX4 plan ids on the wire."""

from __future__ import annotations

import threading
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as shipped

from gcs.mavlink import dialect
from gcs.mavlink.protocol import MissionClient
from gcs.mavlink.transport import PLAN_IDS, mavlink2, open_transport
from gcs.mavlink.upload import PymavlinkBackend, UploadState, VehicleLink, upload_fleet
from planner.model import Mission, Plan
from sitl_mocks.fleet import MockFleet
from tests.support.links import vehicle_links


def test_the_link_speaks_the_generated_dialect() -> None:
    assert PLAN_IDS
    assert mavlink2.__name__.endswith(dialect.MODULE)
    for name, fields in dialect.PLAN_ID_FIELDS.items():
        cls = next(c for c in mavlink2.mavlink_map.values() if c.msgname == name)
        assert set(fields) <= set(cls.fieldnames)
    # everything the shipped dialect has in common with it is byte-identical on the wire
    shared = (mavlink2.mavlink_map.keys() & shipped.mavlink_map.keys()) - dialect.KNOWN_CHANGES.keys()
    assert len(shared) > 250
    assert all(mavlink2.mavlink_map[i].crc_extra == shipped.mavlink_map[i].crc_extra for i in shared)


def test_generation_is_reproducible(tmp_path: Path) -> None:
    a = dialect.generate(tmp_path / "a").read_bytes()
    b = dialect.generate(tmp_path / "b").read_bytes()
    assert a == b
    cached = dialect.cache_dir() / dialect.definitions_key() / f"{dialect.MODULE}.py"
    assert cached.read_bytes() == a


def test_altered_definitions_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(dialect.XML_FILES, "common.xml", "0" * 64)
    with pytest.raises(dialect.DialectError, match="not the pinned one"):
        dialect.generate(tmp_path)


def test_an_incompatible_dialect_is_refused() -> None:
    heartbeat = SimpleNamespace(msgname="HEARTBEAT", crc_extra=1, fieldnames=[])
    with pytest.raises(dialect.DialectError, match="not wire compatible"):
        dialect.check(SimpleNamespace(mavlink_map={0: heartbeat}), shipped)  # type: ignore[arg-type]
    with pytest.raises(dialect.DialectError, match="lacks opaque_id"):
        dialect.check(shipped, shipped)


def test_plan_ids_interoperate_with_the_shipped_dialect() -> None:
    """An old peer decodes our MISSION_ACK without the id; a frame from an old peer decodes here with id 0."""
    new, old = mavlink2.MAVLink(None, 1, 1), shipped.MAVLink(None, 1, 1)
    frame = mavlink2.MAVLink_mission_ack_message(255, 190, 0, 1, 0xDEADBEEF).pack(new)
    got = old.decode(bytearray(frame))
    assert (got.get_type(), got.type, got.mission_type) == ("MISSION_ACK", 0, 1)
    back = new.decode(bytearray(shipped.MAVLink_mission_ack_message(255, 190, 0, 1).pack(old)))
    assert back.opaque_id == 0 and back.mission_type == 1
    assert new.decode(bytearray(frame)).opaque_id == 0xDEADBEEF


def test_px4_mock_sends_its_plan_ids(plan: Plan, mission: Mission, home: tuple[float, float, float]) -> None:
    with MockFleet(1, "px4", home=home) as fleet:
        vehicle = fleet.vehicles[0]
        r = upload_fleet(plan, mission, vehicle_links(fleet, ["uav1"]))["uav1"]
        assert r.state is UploadState.VERIFIED, r.error
        want = {"mission": vehicle.plan_id(0), "fence": vehicle.plan_id(1), "rally": vehicle.plan_id(2)}
        assert r.plan_ids == want and all(want.values()) and len(set(want.values())) == 3
        client = MissionClient(open_transport(fleet.urls[0]), 1)
        try:
            client.wait_heartbeat(5.0)
            current = client.next_message(frozenset({"MISSION_CURRENT"}), 3.0)
            assert current is not None
            assert (current.mission_id, current.fence_id, current.rally_points_id) == tuple(want.values())
            client.download(1)
            assert client.last_count_opaque_id == want["fence"]
        finally:
            client.transport.close()


def test_ardupilot_mock_has_no_plan_ids(plan: Plan, mission: Mission, home: tuple[float, float, float]) -> None:
    with MockFleet(1, "ardupilot", home=home) as fleet:
        r = upload_fleet(plan, mission, vehicle_links(fleet, ["uav1"]))["uav1"]
        assert r.state is UploadState.VERIFIED, r.error
        assert r.plan_ids == {}


def test_a_plan_id_other_than_the_acknowledged_one_is_noted() -> None:
    backend = PymavlinkBackend(VehicleLink("udpout://127.0.0.1:1"), threading.Event())
    backend._acked[0], backend._read[0] = 0x1234, 0x1234
    assert backend.plan_id(0) == 0x1234 and backend.id_notes == []
    backend._read[0] = 0x9999  # the items matched, so the read-back id is the vehicle's
    assert backend.plan_id(0) == 0x9999
    assert "0x00001234 acknowledged, 0x00009999 read back" in backend.id_notes[0]
