"""The public API of ``gcs.mavlink`` (like httpx's tests/test_exported_members): every name in ``__all__``
is importable from ``gcs.mavlink``, is defined by the link layer itself, and the set is the documented one."""

from __future__ import annotations

import subprocess
import sys

import gcs.mavlink

EXPECTED = {
    # uploads (verified by download)
    "upload_fleet", "upload_vehicle", "upload_world", "plans_for", "UploadOptions", "UploadResult", "VehicleLink",
    "VehiclePlans", "VehicleProgress", "UploadState", "VehicleActivity", "PartResult", "PartState",
    # the items
    "build_mission", "BuildOptions", "BuiltMission", "LegTiming", "MissionBuildError", "MissionTooLarge",
    "build_fence", "FenceOptions", "FenceDecision", "FencePlan", "MissionItem", "MissionType", "Autopilot",
    "compare_plans", "AltitudeFrame", "LocalFrame", "export_plan",
    # flying
    "fly_trajectories", "start_fleet_missions", "TrajectoryOptions", "TrajectoryResult",
    # links and the protocol
    "open_transport", "parse_url", "Transport", "TransportError", "MissionClient", "MissionProtocolError",
    "FailureKind", "LinkTiming",
}


def test_all_exports_are_the_public_api() -> None:
    """__all__ is exactly the documented set, each name once, sorted."""
    assert set(gcs.mavlink.__all__) == EXPECTED
    assert len(gcs.mavlink.__all__) == len(EXPECTED)
    assert list(gcs.mavlink.__all__) == sorted(gcs.mavlink.__all__)


def test_every_exported_member_resolves_to_the_link_layer() -> None:
    """Each name loads, is the object of its home module (one definition), and is listed by dir()."""
    for name in gcs.mavlink.__all__:
        member = getattr(gcs.mavlink, name)
        module = getattr(member, "__module__", "") or ""
        if module == "typing":  # a Literal alias (Autopilot, PartState) has no module of its own
            continue
        assert module.startswith("gcs.mavlink."), f"gcs.mavlink.{name} comes from {module!r}"
        assert getattr(sys.modules[module], name) is member
        assert name in dir(gcs.mavlink)


def test_one_upload_state_for_the_link_the_jobs_and_the_api() -> None:
    """UploadState has one definition; the API's vehicle state is typed with it."""
    from gcs.api.schemas import VehicleUpload
    from gcs.mavlink import states, upload

    assert upload.UploadState is states.UploadState is gcs.mavlink.UploadState
    assert VehicleUpload.model_validate({"state": "no-link"}).state is states.UploadState.NO_LINK
    assert VehicleUpload.model_validate({"state": "idle"}).state is states.VehicleActivity.IDLE


def test_an_unknown_name_is_an_attribute_error() -> None:
    try:
        gcs.mavlink.not_a_member  # type: ignore[attr-defined]  # noqa: B018
    except AttributeError as exc:
        assert "not_a_member" in str(exc)
    else:
        raise AssertionError("gcs.mavlink.not_a_member should not exist")


def test_the_light_states_module_does_not_load_the_link_layer() -> None:
    """The API types its bodies with gcs.mavlink.states; that import must not pull in pymavlink or fcl."""
    code = ("import sys, gcs.mavlink.states, gcs.api.schemas; "
            "print(sorted(m for m in ('pymavlink', 'fcl', 'gcs.mavlink.upload') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
