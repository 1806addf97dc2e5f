"""Which altitude reference mission items carry: relative to home, AMSL, or ArduPilot's terrain frame.

The upload's choice (``BuildOptions.altitude_frame``: relative, the default, or AMSL) holds unless the
mission asks for the terrain frame (``terrain.upload_frame: "terrain"``): then every positional item
after home is ``MAV_FRAME_GLOBAL_TERRAIN_ALT_INT`` with its altitude above the mission's DEM at the
item (planned AMSL minus the DEM there), so the vehicle holds the planned height above its own
terrain model, which the GCS fills from the same DEM (``gcs.mavlink.terrain_data``). Refused, with
the reason, for PX4 (v1.16 has no terrain frame in missions), for a mission without a DEM (nothing to
serve the vehicle), and by ``vehicle_terrain_refusal`` for a vehicle that reports no terrain support.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame
from gcs.mavlink.items import Frame
from planner.model import Mission

if TYPE_CHECKING:
    from gcs.mavlink.terrain_data import GroundAmsl
    from gcs.mavlink.transport import Message

AddItem = Callable[[int, int, tuple[float, float, float, float], tuple[int, int, float]], None]
TERRAIN_FRAME = int(Frame.GLOBAL_TERRAIN_ALT_INT)


def wants_terrain_frame(mission: Mission) -> bool:
    """Whether the mission asks for its items in the terrain frame."""
    return mission.terrain is not None and mission.terrain.upload_frame == "terrain"


def terrain_frame_refusal(mission: Mission, autopilot: str) -> str | None:
    """Why the terrain frame cannot be written for this mission and autopilot (None: it can, or is not asked for)."""
    if not wants_terrain_frame(mission):
        return None
    if autopilot == "px4":
        return ("PX4 does not support MAV_FRAME_GLOBAL_TERRAIN_ALT_INT mission items (v1.16): upload AMSL "
                "(terrain.upload_frame 'default' with --amsl) for a mission over a DEM")
    if autopilot != "ardupilot":
        return f"the terrain frame is written for ArduPilot only, not {autopilot!r}"
    terrain = mission.terrain
    if terrain is None or terrain.kind != "dem" or terrain.grid is None:
        return ("the terrain frame needs the mission's DEM (terrain.kind 'dem', read into terrain.grid): the GCS "
                "serves it to the vehicle's TERRAIN_REQUEST; a flat-ground mission has none")
    return None


def item_writer(choice: AltitudeFrame, mission: Mission, autopilot: str, frame: LocalFrame, home_z: float,
                add: AddItem) -> tuple[int, Callable[[float], float], AddItem]:
    """The builder's (positional frame, altitude of a local z, item adder) for this mission and vehicle.

    Without the terrain frame: the upload's choice, ``add`` unchanged. With it: the altitude is AMSL and
    the adder rewrites each positional item to its height above the DEM under the item's lat / lon.
    """
    refusal = terrain_frame_refusal(mission, autopilot)
    if refusal is not None:
        from gcs.mavlink.builder import MissionBuildError

        raise MissionBuildError(f"terrain frame refused: {refusal}")
    if not wants_terrain_frame(mission):
        return choice.mav_frame, lambda z: frame.altitude(z, home_z, choice), add
    ground = dem_ground_amsl(mission, frame)

    def add_terrain(cmd: int, frame_: int, params: tuple[float, float, float, float],
                    xyz: tuple[int, int, float]) -> None:
        if frame_ != TERRAIN_FRAME:
            add(cmd, frame_, params, xyz)
            return
        g = float(ground(np.array([xyz[0] * 1e-7]), np.array([xyz[1] * 1e-7]))[0])
        add(cmd, frame_, params, (xyz[0], xyz[1], xyz[2] - g))

    return TERRAIN_FRAME, lambda z: frame.alt0 + z, add_terrain


def dem_ground_amsl(mission: Mission, frame: LocalFrame) -> GroundAmsl:
    """The mission's DEM (metres AMSL) at (lat, lon) degree arrays; NaN off the grid."""
    from gcs.mavlink.terrain_data import ground_of
    from planner.world.terrain import Heightfield

    assert mission.terrain is not None and mission.terrain.grid is not None
    return ground_of(frame, Heightfield.from_grid(mission.terrain.grid))


def describe(mission: Mission, choice: AltitudeFrame, home_amsl: float) -> str:
    """Which altitude reference the items carry, for the operator."""
    if wants_terrain_frame(mission):
        return ("altitudes written above terrain (MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), the vehicle's terrain data "
                "served from the mission's DEM")
    return choice.describe(home_amsl)


def vehicle_terrain_refusal(report: Message) -> str | None:
    """Why a vehicle cannot fly terrain-frame items, from its answer to TERRAIN_CHECK (None: it can)."""
    if report is None:
        return ("the vehicle does not answer TERRAIN_CHECK: it has no terrain support (ArduPilot TERRAIN_ENABLE 0 "
                "or a build without AP_Terrain), so the terrain frame is refused")
    if int(report.spacing) == 0:
        pending = int(report.pending)
        waiting = (f"{pending} 4x4 blocks still pending: it asks for them only on a link that streams its "
                   "TERRAIN_REQUEST, answered by gcs.mavlink.terrain_data.TerrainServer, which asks for that "
                   "stream (ArduCopter 4.7: EXTRA3, parameter MAVn_EXTRA3)") if pending else "and requests none"
        return f"the vehicle has no terrain data at the mission ({waiting}), so the terrain frame is refused"
    return None
