"""The lossy link against the real autopilots: 20 uploads per autopilot through a UDP proxy that loses,
duplicates and reorders 10 % of the datagrams each way. Every upload is verified or honestly failed; a
verified one is what the vehicle holds (read back over a clean link), and after a failure the vehicle
still holds the previous mission (or, when the error says so, the new one it accepted but could not show)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from gcs.mavlink.builder import BuildOptions
from gcs.mavlink.items import MissionItem, MissionType, compare_plans
from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.upload import UploadOptions, UploadState, VehicleLink, plans_for, upload_fleet
from planner.model import Mission, Plan
from sitl_mocks.udp_proxy import LinkFaults, UdpProxy
from tests.sitl.conftest import ARTIFACTS, FleetFactory
from tests.sitl.test_upload import held as read_back
from tests.support.plans import home_of

pytestmark = pytest.mark.sitl
UAV = "uav01"

UPLOADS = 20
TIMING = LinkTiming(timeout=0.6, item_timeout=0.12, retries=8)  # loopback to a 5x SITL answers in ms
BAD = LinkFaults(loss=0.10, duplicate=0.10, reorder=0.10, seed=12)


def test_twenty_uploads_over_a_lossy_link_are_verified_or_honestly_failed(
        autopilot: Any, sitl_fleet: FleetFactory, city: tuple[Mission, Plan]) -> None:
    mission, plan = city
    fleet = sitl_fleet(autopilot, home=home_of(mission))
    vehicle_port = int(fleet.urls[0].rsplit(":", 1)[1])
    # two different missions (chord tolerances) take turns, so every upload changes what the vehicle holds
    variants = [BuildOptions(chord_tolerance=t) for t in (1.0, 3.0)]
    items = [plans_for(plan, mission, UAV, autopilot, UploadOptions(build=b)).built.items for b in variants]
    assert compare_plans(items[0], items[1], autopilot) is not None
    outcomes: list[str] = []
    with UdpProxy(vehicle_port, BAD) as proxy:
        link = {UAV: VehicleLink(proxy.gcs_url, autopilot, system_id=fleet.system_ids[0], timing=TIMING)}
        held: list[MissionItem] | None = None  # what the vehicle held before this upload (clean read)
        for k in range(UPLOADS):
            new = items[k % 2]
            options = UploadOptions(build=variants[k % 2], fence=False, rally=False, connect_timeout=20.0)
            r = upload_fleet(plan, mission, link, options)[UAV]
            proxy.faults = LinkFaults()  # read what the vehicle holds over the same port, without faults
            now = read_back(fleet, proxy.gcs_url, (MissionType.MISSION,))[MissionType.MISSION]
            proxy.faults = replace(BAD, seed=BAD.seed + k + 1)
            outcomes.append(r.state.value)
            print(f"upload {k}: {r.state.value} in {r.seconds:.1f} s{': ' + r.error if r.error else ''}")
            if not r.ok:
                print(f"  the vehicle said: {fleet.vehicles[0].statustexts()[-4:]}")
            if r.state is UploadState.VERIFIED:
                assert compare_plans(new, now, autopilot) is None, f"upload {k}: verified, vehicle holds others"
            else:
                assert r.state in (UploadState.FAILED, UploadState.NO_LINK), (k, r.state, r.error)
                error = r.error or ""
                assert error, f"upload {k}: a failure without a reason"
                if "may now be partly the new one" in error:
                    outcomes[-1] = "failed, told the mission is not safe"  # honest: ArduPilot half-written
                elif "accepted but could not be read back" in error and "restored" not in error:
                    assert compare_plans(new, now, autopilot) is None, f"upload {k}: accepted, yet not held"
                elif held is not None:
                    assert compare_plans(held, now, autopilot) is None, f"upload {k}: failed, the old mission is gone"
            held = now
        stats = (proxy.up.stats, proxy.down.stats)
    summary = (f"{autopilot}: {outcomes.count('verified')}/{UPLOADS} verified over 10 % loss/dup/reorder; "
               f"GCS->vehicle {stats[0]}, vehicle->GCS {stats[1]}; outcomes {outcomes}")
    print("\n" + summary)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"lossy-{autopilot}.txt").write_text(summary + "\n")  # what CI ran, kept either way
    assert stats[0].lost > 0 and stats[0].duplicated > 0 and stats[0].reordered > 0  # the faults really ran
    assert outcomes.count("verified") >= UPLOADS // 2, outcomes
