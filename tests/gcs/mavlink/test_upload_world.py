"""The obstacle World of an upload is built once: every UAV's mission build, every thinning retry and
every transfer retry of the service's upload share it (issue 16)."""

from __future__ import annotations

import pytest

from gcs.mavlink.builder import BuildOptions
from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.upload import UploadOptions, UploadState, VehicleLink, upload_fleet
from planner.world.world import World
from tests.support.plans import example_mission, straight_plan


@pytest.fixture
def world_builds(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts World.from_geometry calls (from_mission goes through it too)."""
    calls: list[int] = []
    real = World.from_geometry.__func__  # type: ignore[attr-defined]

    def counted(cls: type[World], *args: object, **kwargs: object) -> World:
        calls.append(1)
        world: World = real(cls, *args, **kwargs)
        return world

    monkeypatch.setattr(World, "from_geometry", classmethod(counted))
    return calls


def test_one_world_for_every_uav_and_every_thinning_retry(world_builds: list[int]) -> None:
    """Two UAVs, a mission thinned to fit a small item limit (several builds each): one World."""
    mission = example_mission()
    assert mission.obstacles
    plan = straight_plan(mission, {"uav1": ["t01", "t06"], "uav2": ["t02", "t03"]}, cruise_altitude=30.0)
    dead = LinkTiming(0.05, 0.05, 0)
    links = {u: VehicleLink(url=f"udpout://127.0.0.1:{9 + k}", timing=dead) for k, u in enumerate(("uav1", "uav2"))}
    options = UploadOptions(build=BuildOptions(chord_tolerance=0.01, item_limit=15, thin_to_fit=True),
                            connect_timeout=0.2)
    results = upload_fleet(plan, mission, links, options)
    assert {r.state for r in results.values()} == {UploadState.NO_LINK}  # built, then nobody answered
    assert all(r.mission_items <= 15 for r in results.values())
    assert any("thinned" in n for r in results.values() for n in r.notes), [r.notes for r in results.values()]
    assert len(world_builds) == 1


def test_the_service_upload_and_its_retries_share_one_world(world_builds: list[int]) -> None:
    """The jobs' upload function builds the World once for the first transfer and every retry."""
    from gcs.jobs import default_upload_function

    mission = example_mission()
    plan = straight_plan(mission, {"uav1": ["t01", "t06"]}, cruise_altitude=30.0)
    upload = default_upload_function(0.2, attempts=3)
    result = upload(plan, mission, {"uav1": VehicleLink(url="udpout://127.0.0.1:9", timing=LinkTiming(0.05, 0.05, 0))},
                    lambda uav, state: None)
    assert result["uav1"]["state"] == "no-link" and result["uav1"]["attempts"] == 1  # no-link: not retried
    assert len(world_builds) == 1
