"""The GCS side of the MAVLink terrain protocol: TERRAIN_REQUEST answered with TERRAIN_DATA from the mission's DEM.

ArduPilot (AP_Terrain) keeps its ground model in grids of 28 x 32 points ``TERRAIN_SPACING`` metres
apart (north x, east y), filled as 7 x 8 blocks of 4 x 4 points. A TERRAIN_REQUEST names a grid's
south-west corner, its spacing and a 56-bit mask of the blocks it lacks; the GCS answers each bit
with one TERRAIN_DATA (same lat / lon / spacing, ``gridbit`` = the bit): block n = gridbit // 8
north, e = gridbit % 8 east, ``data[4 x + y]`` the ground (int16 metres AMSL) at x spacings north
and y spacings east of the block's corner. Offsets follow AP's ``Location::offset`` (a flat earth of
1.1131884502145034 cm per 1e-7 degree, longitudes scaled by the cosine of the mid latitude). The
heights sent are rounded *up* to the metre: the vehicle's ground is never below the DEM's at a grid
point. Points the DEM does not cover get ``outside`` (the servers built by ``TerrainServer.of`` use the
DEM's highest ground): AP asks for whole grids (3 x 3 around the vehicle, 28 x 32 points each) and keeps
asking for the grid it is in until every block has come, so a block left unanswered at the DEM's edge
would stall the data the mission needs; a vehicle that strays off the DEM sees the ground high, never low.
TERRAIN_CHECK / TERRAIN_REPORT (``pending`` blocks, ``spacing`` 0 = no data) tell the GCS
whether the vehicle has what a mission needs (``terrain_report``).

The upload of a terrain-frame mission serves the vehicle on its own link (``ServedLink``: every message
the upload reads is shown to the server first) from connecting until the link closes, and writes
nothing before the vehicle reports terrain data at every terrain-frame item (``ServedLink.wait_ready``).

ArduPilot sends TERRAIN_REQUEST only on links that stream it (``MSG_TERRAIN``, mapped from message id
133; on 4.7 its SRn_ stream-rate parameters are named MAVn_, so an ``SR2_EXTRA3`` is silently unknown).
The server therefore asks for it itself, with SET_MESSAGE_INTERVAL on the link it serves, once it has
heard the vehicle there (a ``udpin`` link drops what it sends before it knows its peer), and repeats
the request until the vehicle's COMMAND_ACK accepts it (docs/mavlink.md, "Terrain frame").
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from gcs.mavlink.transport import Message, Transport, mavlink2

if TYPE_CHECKING:
    from gcs.mavlink.geodesy import LocalFrame
    from planner.model import Mission
    from planner.world.terrain import Heightfield

GroundAmsl = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]
"""Ground (metres AMSL) at (lat, lon) degree arrays; NaN where the model has no data."""

LOCATION_SCALING_FACTOR = 0.011131884502145034  # metres per 1e-7 degree of latitude (AP_Math)
BLOCKS_NORTH, BLOCKS_EAST, BLOCK = 7, 8, 4
TERRAIN_REQUEST_ID = 133
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER = 6, 18


def offset_e7(lat_e7: int, lon_e7: int, north: NDArray[np.float64], east: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lat, lon) in degrees of points ``north`` / ``east`` metres from (lat_e7, lon_e7), as ArduPilot computes them."""
    dlat = north / LOCATION_SCALING_FACTOR
    mid = (lat_e7 + dlat / 2.0) * 1e-7
    scale = np.maximum(np.cos(np.radians(mid)), 0.01)
    dlon = east / LOCATION_SCALING_FACTOR / scale
    return (lat_e7 + dlat) * 1e-7, (lon_e7 + dlon) * 1e-7


def blocks_for(ground: GroundAmsl, lat_e7: int, lon_e7: int, spacing: int, mask: int,
               outside: float | None = None) -> list[Message]:
    """One TERRAIN_DATA per set bit of ``mask``; points the model does not cover get ``outside``, or (None)
    their block is skipped."""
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
        if outside is not None:
            h = np.where(np.isfinite(h), h, outside)
        if not np.all(np.isfinite(h)):
            continue
        data = [int(v) for v in np.clip(np.ceil(h - 1e-6), -32768, 32767)]
        out.append(mavlink2.MAVLink_terrain_data_message(lat_e7, lon_e7, spacing, bit, data))
    return out


@dataclass
class TerrainServer:
    """Answers every TERRAIN_REQUEST it is shown; counts what it did (for the upload's report)."""

    ground: GroundAmsl
    outside: float | None = None  # metres AMSL sent where ``ground`` has no data (None: such blocks are skipped)
    request_interval_s: float = 0.5  # how often the vehicle is asked to send its TERRAIN_REQUEST
    requests: int = 0
    blocks_sent: int = 0
    uncovered: int = 0
    reports: list[Message] = field(default_factory=list)
    stream_acked: bool = False  # the vehicle accepted SET_MESSAGE_INTERVAL for TERRAIN_REQUEST
    stream_asks: int = 0
    _last_ask: float = -1e9

    @classmethod
    def of(cls, frame: LocalFrame, heightfield: Heightfield) -> TerrainServer:
        """A server of the mission's DEM (``ground_of``), its highest ground sent off the DEM."""
        top = heightfield.cell_max()
        return cls(ground_of(frame, heightfield), outside=float(np.nanmax(top)) + float(frame.alt0))

    @classmethod
    def for_mission(cls, mission: Mission) -> TerrainServer | None:
        """A server of the mission's DEM when its items go up in the terrain frame (None otherwise)."""
        from gcs.mavlink.altitude import wants_terrain_frame
        from gcs.mavlink.geodesy import LocalFrame
        from planner.world.terrain import Heightfield

        if not wants_terrain_frame(mission) or mission.terrain is None or mission.terrain.grid is None:
            return None
        return cls.of(LocalFrame.of(mission.origin), Heightfield.from_grid(mission.terrain.grid))

    def handle(self, msg: Message, send: Callable[[Message], None]) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
            self._ask_stream(msg.get_srcSystem(), msg.get_srcComponent(), send)
        elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and msg.result == 0:
            self.stream_acked = True
        elif kind == "TERRAIN_REQUEST":
            self.requests += 1
            answer = blocks_for(self.ground, msg.lat, msg.lon, msg.grid_spacing, msg.mask, self.outside)
            self.uncovered += bin(msg.mask & (2 ** 56 - 1)).count("1") - len(answer)
            for m in answer:
                send(m)
            self.blocks_sent += len(answer)
        elif kind == "TERRAIN_REPORT":
            self.reports = [*self.reports[-199:], msg]

    def _ask_stream(self, system: int, component: int, send: Callable[[Message], None]) -> None:
        """SET_MESSAGE_INTERVAL for TERRAIN_REQUEST to the vehicle just heard, once a second until acked."""
        now = time.monotonic()
        if self.stream_acked or now - self._last_ask < 1.0:
            return
        self._last_ask = now
        self.stream_asks += 1
        send(mavlink2.MAVLink_command_long_message(system, component, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                   TERRAIN_REQUEST_ID, self.request_interval_s * 1e6,
                                                   0, 0, 0, 0, 0))

    def check(self, link: Transport, lat: float, lon: float, timeout: float = 3.0) -> Message:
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

    def summary(self) -> str:
        """What the server did, for the upload's notes."""
        return (f"terrain: {self.requests} TERRAIN_REQUESTs answered with {self.blocks_sent} TERRAIN_DATA blocks "
                f"from the mission's DEM ({self.uncovered} blocks off it skipped)")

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


class ServedLink:
    """A link with a TerrainServer on it: each message received is shown to the server (its answers go out on
    the same link) before the caller gets it, so the vehicle is served while the upload reads its link."""

    def __init__(self, inner: Transport, server: TerrainServer) -> None:
        self.inner, self.server = inner, server

    def send(self, msg: Message) -> None:
        self.inner.send(msg)

    def recv(self, timeout: float) -> Message | None:
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.server.handle(msg, self.inner.send)
        return msg

    def close(self) -> None:
        self.inner.close()

    def wait_ready(self, points: Sequence[tuple[float, float]], timeout: float,
                   cancel: threading.Event | None = None) -> str | None:
        """TERRAIN_CHECK at every (lat, lon) once a second, serving meanwhile, until the vehicle reports terrain data
        at each; None then, else why not (``vehicle_terrain_refusal`` of a point still without data)."""
        from gcs.mavlink.altitude import vehicle_terrain_refusal

        want = sorted({(round(lat * 1e7), round(lon * 1e7)) for lat, lon in points})
        latest: dict[tuple[int, int], Message] = {}
        deadline, next_check = time.monotonic() + timeout, 0.0
        while missing := [p for p in want if vehicle_terrain_refusal(latest.get(p)) is not None]:
            now = time.monotonic()
            if now >= deadline or (cancel is not None and cancel.is_set()):
                why = vehicle_terrain_refusal(latest.get(missing[0]))
                return f"after {timeout:g} s, {len(missing)} of {len(want)} terrain-frame item positions: {why}"
            if now >= next_check:
                next_check = now + 1.0
                for lat_e7, lon_e7 in missing:
                    self.send(mavlink2.MAVLink_terrain_check_message(lat_e7, lon_e7))
            msg = self.recv(min(0.2, deadline - now))
            if msg is not None and msg.get_type() == "TERRAIN_REPORT":
                latest[(int(msg.lat), int(msg.lon))] = msg
        return None


def terrain_report(link: Transport, lat: float, lon: float, timeout: float = 3.0,
                   on_other: Callable[[Message], None] | None = None) -> Message:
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


def ground_of(frame: LocalFrame, heightfield: Heightfield) -> GroundAmsl:
    """The mission's DEM as metres AMSL at (lat, lon): its local heightfield through the mission's frame."""

    def ground(lat: NDArray[np.float64], lon: NDArray[np.float64]) -> NDArray[np.float64]:
        local = frame.to_local(np.stack([lat, lon, np.zeros_like(lat)], axis=-1))
        out: NDArray[np.float64] = heightfield.ground(local[..., 0], local[..., 1]) + frame.alt0
        return out

    return ground


def grid_extent_m(spacing: int) -> tuple[float, float]:
    """Metres north / east one AP terrain grid spans (28 x 32 points)."""
    return (BLOCKS_NORTH * BLOCK - 1) * spacing, (BLOCKS_EAST * BLOCK - 1) * spacing


