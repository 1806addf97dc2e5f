"""Local ENU metres at the mission origin <-> WGS84, and the altitude frame of mission items.

Exact ellipsoidal ENU (pymap3d, through ``planner.geo``), not a flat-earth approximation: the
round trip stays far below 1 mm over a mission area of tens of kilometres. MAVLink carries
degrees * 1e7 as integers (about 1.1 cm of latitude), so the mission builder, not this module,
decides how positions are quantised.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from planner.geo import GeoFrame
from planner.model import Origin


class AltitudeFrame(Enum):
    """How mission-item altitudes are expressed."""

    RELATIVE = "relative"  # metres above home (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), the default
    AMSL = "amsl"  # metres above mean sea level (MAV_FRAME_GLOBAL_INT)

    @property
    def mav_frame(self) -> int:
        return 6 if self is AltitudeFrame.RELATIVE else 5

    def describe(self, home_amsl: float) -> str:
        """Which altitude reference the items carry, for the operator (the depot's AMSL altitude given)."""
        if self is AltitudeFrame.AMSL:
            return "altitudes written AMSL (MAV_FRAME_GLOBAL_INT)"
        return (f"altitudes written relative to home (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), home taken at the depot, "
                f"{home_amsl:.2f} m AMSL: right only if the vehicle's home is there")


@dataclass(frozen=True)
class LocalFrame:
    """The mission's local frame (``planner.geo.GeoFrame``): z = 0 is ``origin.alt`` metres AMSL.

    x, y are the ENU east / north of the point's foot at the origin's altitude and z the altitude
    above ``origin.alt``, so the geographic input the planner resolved maps back exactly here.
    """

    lat0: float
    lon0: float
    alt0: float

    @classmethod
    def of(cls, origin: Origin) -> LocalFrame:
        return cls(origin.lat, origin.lon, origin.alt)

    @property
    def geo(self) -> GeoFrame:
        return GeoFrame(self.lat0, self.lon0, self.alt0)

    def to_geodetic(self, enu: NDArray[np.float64]) -> NDArray[np.float64]:
        """[..., 3] local metres -> [..., 3] (lat deg, lon deg, alt m AMSL)."""
        return self.geo.to_geodetic(enu)

    def to_local(self, lla: NDArray[np.float64]) -> NDArray[np.float64]:
        """[..., 3] (lat deg, lon deg, alt m AMSL) -> [..., 3] local metres."""
        g = np.asarray(lla, dtype=np.float64)
        return self.geo.to_local(g[..., 0], g[..., 1], g[..., 2])

    def altitude(self, z_local: float, home_z: float, frame: AltitudeFrame) -> float:
        """The altitude field of an item at local height ``z_local`` when home is at ``home_z``.

        The ground is flat (the mission contract), so relative altitude is the local height above
        the home point and AMSL is the origin altitude plus the local height.
        """
        return z_local - home_z if frame is AltitudeFrame.RELATIVE else self.alt0 + z_local


def to_e7(deg: float) -> int:
    """Degrees -> the int32 degrees * 1e7 of MISSION_ITEM_INT (rounded, not truncated)."""
    return round(deg * 1e7)
