"""A datagram-level UDP fault proxy between a GCS and a real (SITL) vehicle: loss, duplication, reordering.

    proxy = UdpProxy(vehicle_port=14600, faults=LinkFaults(loss=0.1, duplicate=0.1, reorder=0.1, seed=1))
    with proxy:
        proxy.gcs_url      # udpin://127.0.0.1:<free port>: connect the GCS here instead of 14600

The vehicle keeps sending where it always does (``vehicle_port``: ArduCopter's ``--serial0 udpclient``
target, PX4's API-link remote port ``14540 + N``); the proxy listens there in its place, forwards every
datagram to the GCS's port and every answer back to the vehicle's last source address, and on the way
drops, duplicates or holds back (reorders) whole datagrams, each direction with its own seeded random
stream so a run is reproducible. Stdlib only: it never parses MAVLink, exactly like a bad radio.
"""

from __future__ import annotations

import contextlib
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field

from sitl_mocks.faults import check_link_faults
from sitl_mocks.wire import Looping


@dataclass(frozen=True)
class LinkFaults:
    """Per-datagram probabilities (0..1), in each direction; ``hold`` bounds how long a reordered datagram
    waits for the next one to overtake it."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: float = 0.0  # seconds added to every datagram
    hold: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        check_link_faults(self, "", {"delay": self.delay})
        if self.hold <= 0:
            raise ValueError("hold must be > 0 seconds")


@dataclass
class DirectionStats:
    received: int = 0
    sent: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0


@dataclass
class _Direction:
    rng: random.Random
    stats: DirectionStats = field(default_factory=DirectionStats)
    held: tuple[float, bytes] | None = None  # a datagram waiting to be overtaken: (release time, data)
    queue: list[tuple[float, bytes]] = field(default_factory=list)  # (due, data), for the delay


class UdpProxy(Looping):
    """Forwards datagrams between a vehicle's port and a GCS port with faults (see the module doc)."""

    def __init__(self, vehicle_port: int, faults: LinkFaults | None = None, gcs_port: int = 0,
                 host: str = "127.0.0.1") -> None:
        self.faults = faults or LinkFaults()
        self.host = host
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((host, vehicle_port))
        if gcs_port == 0:  # a free port for the GCS to listen on
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            probe.bind((host, 0))
            gcs_port = probe.getsockname()[1]
            probe.close()
        self.gcs_port = gcs_port
        self._gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs_side.bind((host, 0))
        self._vehicle_addr: tuple[str, int] | None = None
        self.up = _Direction(random.Random(f"{self.faults.seed}-up"))  # GCS -> vehicle
        self.down = _Direction(random.Random(f"{self.faults.seed}-down"))  # vehicle -> GCS
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def gcs_url(self) -> str:
        return f"udpin://{self.host}:{self.gcs_port}"

    def start(self) -> UdpProxy:
        self.start_loop("udp-proxy")
        return self

    def stop(self) -> None:
        self.stop_loop(2.0)
        for s in (self._vehicle_side, self._gcs_side):
            s.close()

    def __enter__(self) -> UdpProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---------------------------------------------------------------------------------------

    def _emit(self, d: _Direction, data: bytes, now: float) -> None:
        """Loss, duplication and reordering of one datagram; what survives is queued for sending."""
        f = self.faults
        d.stats.received += 1
        if d.rng.random() < f.loss:
            d.stats.lost += 1
            return
        copies = 2 if d.rng.random() < f.duplicate else 1
        d.stats.duplicated += copies - 1
        if d.held is None and d.rng.random() < f.reorder:
            d.held = (now + f.hold, data)  # goes out after the next datagram (or when its hold ends)
            d.stats.reordered += 1
            copies -= 1
        for _ in range(copies):
            d.queue.append((now + f.delay, data))
        if copies and d.held is not None and d.held[1] is not data:
            d.queue.append((now + f.delay, d.held[1]))
            d.held = None

    def _flush(self, d: _Direction, sock: socket.socket, to: tuple[str, int] | None, now: float) -> None:
        if d.held is not None and d.held[0] <= now:
            d.queue.append((now, d.held[1]))
            d.held = None
        due = [q for q in d.queue if q[0] <= now]
        d.queue = [q for q in d.queue if q[0] > now]
        for _, data in due:
            if to is None:
                continue
            with contextlib.suppress(OSError):
                sock.sendto(data, to)
                d.stats.sent += 1

    def _run(self) -> None:
        gcs = (self.host, self.gcs_port)
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._vehicle_side, self._gcs_side], [], [], 0.01)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._vehicle_side:
                    self._vehicle_addr = addr
                    self._emit(self.down, data, now)
                else:
                    self._emit(self.up, data, now)
            self._flush(self.down, self._gcs_side, gcs, now)
            self._flush(self.up, self._vehicle_side, self._vehicle_addr, now)
