"""The process-spread mock fleet: vehicles in child processes take uploads, fly, and give their logs back."""

from __future__ import annotations

import time

import numpy as np
import pytest

from gcs.mavlink.fly import start_fleet_missions
from gcs.mavlink.upload import UploadState, upload_fleet
from planner.model import Mission, Plan
from sitl_mocks.process_fleet import ProcessMockFleet, VehicleSpec
from tests.support.links import vehicle_links


def test_vehicles_in_two_processes_verify_fly_and_return_their_logs(
    mission: Mission, plan: Plan, home: tuple[float, float, float]
) -> None:
    flying = [u for u in plan.uavs if u.tasks and u.trajectory is not None]
    speedup = 40.0
    specs = [VehicleSpec(k + 1, "ardupilot" if k % 2 else "px4", home, speedup) for k in range(len(flying))]
    with ProcessMockFleet(specs, processes=2) as fleet:
        assert len(set(fleet.urls)) == len(specs)
        links = vehicle_links(fleet, [u.uav for u in flying])
        results = upload_fleet(plan, mission, links)
        assert all(r.state is UploadState.VERIFIED for r in results.values()), results
        assert start_fleet_missions(plan, mission, links, time_scale=speedup) == {u.uav: None for u in flying}
        longest = max(u.trajectory.t[-1] for u in flying if u.trajectory is not None)
        deadline = time.monotonic() + 1.5 * longest / speedup + 10
        states = fleet.states()
        while time.monotonic() < deadline:
            states = fleet.states()
            if all(s.samples and not s.armed and s.t > longest / 2 for s in states):
                break
            time.sleep(0.2)
        logs = fleet.logs()
    assert [s.armed for s in states] == [False] * len(specs), states
    for up, log in zip(flying, logs, strict=True):
        z = np.array([s.position[2] for s in log.telemetry])
        assert z.max() > 2.0, f"{up.uav} never took off"
        assert abs(z[-1]) < 0.1, f"{up.uav} did not land"


def test_rejects_an_empty_fleet_and_duplicate_system_ids() -> None:
    with pytest.raises(ValueError, match="at least one"):
        ProcessMockFleet([])
    with pytest.raises(ValueError, match="distinct"):
        ProcessMockFleet([VehicleSpec(1), VehicleSpec(1)])
