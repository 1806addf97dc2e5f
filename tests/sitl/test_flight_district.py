"""A sub-district of the generated city (GeoJSON footprints with heights and holes) over a synthetic DEM, planned
end to end from the GeoJSON + DEM and flown on the real ArduCopter SITL in AUTO, home at the depot (issue 15).

The mission is ``tests/planner/test_terrain_district.py``'s district (2,000 generated footprints, a ridge, a
valley, a slope), cropped to the features within 250 m of the depot, two tasks 8 - 40 m above the ground. The
plan is certified by that module's independent check (shapely footprints, the raster's own ground); it is
uploaded AMSL and judged from the vehicle's own GLOBAL_POSITION_INT: its AMSL altitude minus the raster's
ground is never below the safety margin outside the take-off pad, the track never enters a real building
(worst-case height convention), every task is reached within 2 m. The figures go to
``flight_district_ardupilot.json`` in the SITL artifacts.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.mavlink.builder import BuildOptions, build_mission
from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
from gcs.mavlink.upload import UploadOptions, upload_fleet
from planner.context import PlanContext
from planner.parallel import ProcessPool
from planner.pipeline import plan_mission
from tests.planner.test_terrain_district import (
    RasterGround,
    certify,
    district_over_dem,
    height_above_ground,
    worst_clearance,
)
from tests.sitl.conftest import ARTIFACTS, SPEEDUP, FleetFactory
from tests.sitl.flying import Flown, link_of, samples_of, start_when_ready, wait_landed
from tests.sitl.test_flight_terrain import vehicle_lla
from tests.support.plans import home_of

FIRST_INSTANCE = 50  # this test's SITL instances and ports: 50-59, 15100-15199
BASE_PORT = 15100
FLEET = [{"id": "u1", "autopilot": "ardupilot", "max_speed": 8.0, "max_accel": 2.5, "max_climb_rate": 3.0,
          "max_descent_rate": 2.0, "max_curvature": 0.12, "endurance": 1800.0}]


def _near(obstacle: Any, points: np.ndarray, reach: float) -> bool:
    """Whether an obstacle's footprint (its bounding box) comes within ``reach`` of any point."""
    import shapely

    if obstacle.kind == "cylinder":
        shape = shapely.Point(obstacle.center).buffer(obstacle.radius)
    elif obstacle.kind == "prism":
        shape = shapely.Polygon(obstacle.polygon)
    else:
        return True
    return bool(shapely.dwithin(shape, shapely.points(points[:, :2]), reach).any())


@pytest.mark.timeout(900)
def test_a_sub_district_over_a_dem_flies_clear_of_the_ground_and_the_buildings(
        tmp_path: Path, sitl_fleet: FleetFactory) -> None:
    data, mission, dem = district_over_dem(tmp_path, n_buildings=2000, n_tasks=2, n_uavs=1, spread=120.0,
                                           crop=250.0, fleet=FLEET)
    margin = mission.safety_margin
    plan = plan_mission(mission, context=PlanContext(executor=ProcessPool(1)))
    assert plan.unassigned == []
    planned = certify(data, mission, plan, dem)
    assert min(planned.values()) >= margin - 1e-6, planned
    up = plan.uavs[0]
    assert up.trajectory is not None

    build = BuildOptions(speeds="model", altitude_frame=AltitudeFrame.AMSL)
    built = build_mission(up, mission, "ardupilot", build)
    home = home_of(mission)  # the depot, on the DEM's ground
    fleet = sitl_fleet("ardupilot", 1, home=home, first_instance=FIRST_INSTANCE, base_port=BASE_PORT)
    links = {up.uav: link_of(fleet, 0, "ardupilot", BASE_PORT)}
    options = UploadOptions(build=build, fence=False, rally=False, ceiling=False)
    # The upload builds its fence candidates even with fence=False, and merging touching zones is quadratic
    # in the obstacles (gcs/mavlink/fence.py: minutes at this district's ~500): it gets the obstacles within
    # 60 m of the trajectory, all the builder's chord-clearance check can meet (chords stay within 1 m).
    traj = np.asarray(up.trajectory.position)
    near = [o for o in mission.obstacles if _near(o, traj, 60.0)]
    res = upload_fleet(plan, mission.model_copy(update={"obstacles": near}), links, options)[up.uav]
    assert res.ok, (res.state, res.error)
    start_when_ready(plan, mission, links, SPEEDUP)
    vehicle = fleet.vehicles[0]
    wait_landed(vehicle, 1.6 * up.trajectory.t[-1] / SPEEDUP + 60)

    t, lla, _ = vehicle_lla(vehicle)
    flown = Flown.of(samples_of(vehicle), mission)
    i0, i1 = flown.flight()
    air = (t >= flown.t[i0]) & (t <= flown.t[i1])
    local = LocalFrame.of(mission.origin).to_local(lla[air])  # z from the vehicle's own AMSL altitude
    ground = RasterGround(dem)
    depot = np.asarray(mission.depot.position)
    away = np.hypot(local[:, 0] - depot[0], local[:, 1] - depot[1]) > 1.0
    tasks = {tk.id: np.asarray(tk.position) for tk in mission.tasks}
    got: dict[str, Any] = {
        "autopilot_build": os.environ.get("ARDUPILOT_SITL"),
        "features": len(data["geojson"]["features"]), "obstacles": len(mission.obstacles),
        "item_frames": sorted({int(it.frame) for it in built.items if it.seq > 0 and it.frame != 2}),
        "planned": planned,
        "flown_min_height_above_dem_m": round(height_above_ground(local, mission, ground), 2),
        "flown_min_clearance_from_buildings_m": round(worst_clearance(local[away], data, ground, margin), 2),
        "task_miss_m": {tid: round(float(np.linalg.norm(local - tasks[tid], axis=1).min()), 2) for tid in up.tasks},
        "samples": int(air.sum()), "flown_s": round(float(flown.t[i1] - flown.t[i0]), 1),
        "planned_s": round(float(up.trajectory.t[-1]), 1),
    }
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "flight_district_ardupilot.json").write_text(json.dumps(got, indent=2))
    print(json.dumps(got))
    assert got["item_frames"] == [AltitudeFrame.AMSL.mav_frame], got
    assert got["flown_min_height_above_dem_m"] >= margin, got
    assert got["flown_min_clearance_from_buildings_m"] > 0.0, got  # never inside a real building
    assert max(got["task_miss_m"].values()) <= 2.0, got
