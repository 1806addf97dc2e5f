"""Local ENU metres at the mission origin <-> WGS84, and the altitude frame of mission items.

Exact ellipsoidal ENU (pymap3d), not a flat-earth approximation: the round trip stays far below
1 mm over a mission area of kilometres. MAVLink carries degrees * 1e7 as integers (about 1.1 cm of
latitude), so the mission builder, not this module, decides how positions are quantised.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import pymap3d
from numpy.typing import NDArray

from planner.model import Origin


class AltitudeFrame(Enum):
    """How mission-item altitudes are expressed."""

    RELATIVE = "relative"  # metres above home (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), the default
    AMSL = "amsl"  # metres above mean sea level (MAV_FRAME_GLOBAL_INT)

    @property
    def mav_frame(self) -> int:
        return 6 if self is AltitudeFrame.RELATIVE else 5


@dataclass(frozen=True)
class LocalFrame:
    """The mission's local ENU frame: z = 0 is ``origin.alt`` metres AMSL (flat ground)."""

    lat0: float
    lon0: float
    alt0: float

    @classmethod
    def of(cls, origin: Origin) -> LocalFrame:
        return cls(origin.lat, origin.lon, origin.alt)

    def to_geodetic(self, enu: NDArray[np.float64]) -> NDArray[np.float64]:
        """[..., 3] ENU metres -> [..., 3] (lat deg, lon deg, alt m AMSL)."""
        p = np.asarray(enu, dtype=np.float64)
        lat, lon, alt = pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], self.lat0, self.lon0, self.alt0)
        return np.stack([np.asarray(lat), np.asarray(lon), np.asarray(alt)], axis=-1)

    def to_local(self, lla: NDArray[np.float64]) -> NDArray[np.float64]:
        """[..., 3] (lat deg, lon deg, alt m AMSL) -> [..., 3] ENU metres."""
        g = np.asarray(lla, dtype=np.float64)
        e, n, u = pymap3d.geodetic2enu(g[..., 0], g[..., 1], g[..., 2], self.lat0, self.lon0, self.alt0)
        return np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=-1)

    def altitude(self, z_local: float, home_z: float, frame: AltitudeFrame) -> float:
        """The altitude field of an item at local height ``z_local`` when home is at ``home_z``.

        The ground is flat (the mission contract), so relative altitude is the local height above
        the home point and AMSL is the origin altitude plus the local height.
        """
        return z_local - home_z if frame is AltitudeFrame.RELATIVE else self.alt0 + z_local


def to_e7(deg: float) -> int:
    """Degrees -> the int32 degrees * 1e7 of MISSION_ITEM_INT (rounded, not truncated)."""
    return round(deg * 1e7)
