"""The GCS side of the MAVLink terrain protocol: TERRAIN_REQUEST answered with TERRAIN_DATA from the mission's DEM.

ArduPilot (AP_Terrain) keeps its ground model in grids of 28 x 32 points ``TERRAIN_SPACING`` metres
apart (north x, east y), filled as 7 x 8 blocks of 4 x 4 points. A TERRAIN_REQUEST names a grid's
south-west corner, its spacing and a 56-bit mask of the blocks it lacks; the GCS answers each bit
with one TERRAIN_DATA (same lat / lon / spacing, ``gridbit`` = the bit): block n = gridbit // 8
north, e = gridbit % 8 east, ``data[4 x + y]`` the ground (int16 metres AMSL) at x spacings north
and y spacings east of the block's corner. Offsets follow AP's ``Location::offset`` (a flat earth of
1.1131884502145034 cm per 1e-7 degree, longitudes scaled by the cosine of the mid latitude). The
heights sent are rounded *up* to the metre: the vehicle's ground is never below the DEM's at a grid
point. TERRAIN_CHECK / TERRAIN_REPORT (``pending`` blocks, ``spacing`` 0 = no data) tell the GCS
whether the vehicle has what a mission needs (``terrain_report``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.transport import Message, Transport, mavlink2

GroundAmsl = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]
"""Ground (metres AMSL) at (lat, lon) degree arrays; NaN where the model has no data."""

LOCATION_SCALING_FACTOR = 0.011131884502145034  # metres per 1e-7 degree of latitude (AP_Math)
BLOCKS_NORTH, BLOCKS_EAST, BLOCK = 7, 8, 4


def offset_e7(lat_e7: int, lon_e7: int, north: NDArray[np.float64], east: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lat, lon) in degrees of points ``north`` / ``east`` metres from (lat_e7, lon_e7), as ArduPilot computes them."""
    dlat = north / LOCATION_SCALING_FACTOR
    mid = (lat_e7 + dlat / 2.0) * 1e-7
    scale = np.maximum(np.cos(np.radians(mid)), 0.01)
    dlon = east / LOCATION_SCALING_FACTOR / scale
    return (lat_e7 + dlat) * 1e-7, (lon_e7 + dlon) * 1e-7


def blocks_for(ground: GroundAmsl, lat_e7: int, lon_e7: int, spacing: int, mask: int) -> list[Message]:
    """One TERRAIN_DATA per set bit of ``mask``; bits whose block the model does not cover are skipped."""
    bits = [b for b in range(BLOCKS_NORTH * BLOCKS_EAST) if mask >> b & 1]
    if not bits or spacing <= 0:
        return []
    x, y = np.meshgrid(np.arange(BLOCK), np.arange(BLOCK), indexing="ij")  # data[4 x + y]
    out: list[Message] = []
    for bit in bits:
        n0, e0 = (bit // BLOCKS_EAST) * BLOCK, (bit % BLOCKS_EAST) * BLOCK
        lat, lon = offset_e7(lat_e7, lon_e7, (n0 + x.ravel()).astype(np.float64) * spacing,
                             (e0 + y.ravel()).astype(np.float64) * spacing)
        h = ground(lat, lon)
        if not np.all(np.isfinite(h)):
            continue
        data = [int(v) for v in np.clip(np.ceil(h - 1e-6), -32768, 32767)]
        out.append(mavlink2.MAVLink_terrain_data_message(lat_e7, lon_e7, spacing, bit, data))
    return out


@dataclass
class TerrainServer:
    """Answers every TERRAIN_REQUEST it is shown; counts what it did (for the upload's report)."""

    ground: GroundAmsl
    requests: int = 0
    blocks_sent: int = 0
    uncovered: int = 0
    reports: list[Message] = field(default_factory=list)

    def handle(self, msg: Message, send: Callable[[Message], None]) -> None:
        kind = msg.get_type()
        if kind == "TERRAIN_REQUEST":
            self.requests += 1
            answer = blocks_for(self.ground, msg.lat, msg.lon, msg.grid_spacing, msg.mask)
            self.uncovered += bin(msg.mask & (2 ** 56 - 1)).count("1") - len(answer)
            for m in answer:
                send(m)
            self.blocks_sent += len(answer)
        elif kind == "TERRAIN_REPORT":
            self.reports = [*self.reports[-199:], msg]

    def check(self, link: Transport, lat: float, lon: float, timeout: float = 3.0) -> Any:
        """TERRAIN_CHECK at (lat, lon) on a link this server serves, and the vehicle's TERRAIN_REPORT (or None)."""
        lat_e7, lon_e7 = round(lat * 1e7), round(lon * 1e7)
        seen = len(self.reports)
        link.send(mavlink2.MAVLink_terrain_check_message(lat_e7, lon_e7))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for r in self.reports[max(0, seen - 1):]:
                if abs(r.lat - lat_e7) <= 1 and abs(r.lon - lon_e7) <= 1:
                    return r
            time.sleep(0.05)
        return None

    def serve(self, link: Transport, stop: threading.Event) -> threading.Thread:
        """Serve ``link`` on a daemon thread until ``stop`` is set (the link is the caller's to close)."""

        def run() -> None:
            while not stop.is_set():
                msg = link.recv(0.2)
                if msg is not None:
                    self.handle(msg, link.send)

        thread = threading.Thread(target=run, name="terrain-server", daemon=True)
        thread.start()
        return thread


def terrain_report(link: Transport, lat: float, lon: float, timeout: float = 3.0,
                   on_other: Callable[[Message], None] | None = None) -> Any:
    """TERRAIN_CHECK at (lat, lon) and the vehicle's TERRAIN_REPORT for it, or None (no terrain support)."""
    lat_e7, lon_e7 = round(lat * 1e7), round(lon * 1e7)
    link.send(mavlink2.MAVLink_terrain_check_message(lat_e7, lon_e7))
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = link.recv(min(left, 0.5))
        if msg is None:
            continue
        if msg.get_type() == "TERRAIN_REPORT" and abs(msg.lat - lat_e7) <= 1 and abs(msg.lon - lon_e7) <= 1:
            return msg
        if on_other is not None:
            on_other(msg)
    return None


def ground_of(frame: Any, heightfield: Any) -> GroundAmsl:
    """The mission's DEM as metres AMSL at (lat, lon): its local heightfield through the mission's frame."""

    def ground(lat: NDArray[np.float64], lon: NDArray[np.float64]) -> NDArray[np.float64]:
        local = frame.to_local(np.stack([lat, lon, np.zeros_like(lat)], axis=-1))
        out: NDArray[np.float64] = heightfield.ground(local[..., 0], local[..., 1]) + frame.alt0
        return out

    return ground


def grid_extent_m(spacing: int) -> tuple[float, float]:
    """Metres north / east one AP terrain grid spans (28 x 32 points)."""
    return (BLOCKS_NORTH * BLOCK - 1) * spacing, (BLOCKS_EAST * BLOCK - 1) * spacing


