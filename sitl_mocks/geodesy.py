"""The mock vehicle's own geodesy: local ENU metres at its home <-> WGS84 (pymap3d, ellipsoidal)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import NDArray


@dataclass(frozen=True)
class HomeFrame:
    """East / north / up metres from the home position (lat, lon in degrees, alt AMSL metres)."""

    lat: float
    lon: float
    alt: float

    def to_local(self, lat: float, lon: float, alt: float) -> NDArray[np.float64]:
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, self.lat, self.lon, self.alt)
        return np.array([float(e), float(n), float(u)])

    def to_geodetic(self, enu: NDArray[np.float64]) -> tuple[float, float, float]:
        lat, lon, alt = pymap3d.enu2geodetic(float(enu[0]), float(enu[1]), float(enu[2]), self.lat, self.lon,
                                             self.alt)
        return float(lat), float(lon), float(alt)
