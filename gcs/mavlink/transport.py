"""Message transports: one small interface (send a message, receive one with a timeout) for every link.

Like httpx's transports, the protocol code never sees sockets: ``open_transport(url)`` gives a real
link (UDP / TCP / serial in MAVSDK's URL forms, via pymavlink's mavutil) and ``memory_pair()`` gives
two in-process ends that still encode and decode real MAVLink 2 frames (so float32 rounding and
signing behave as on a wire). Tests and the mock vehicles wrap either one (fault injection).
"""

from __future__ import annotations

import contextlib
import os
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from gcs.mavlink.dialect import load_or_fallback

# the current common.xml through pymavlink's mavgen (plan ids on the wire), see gcs.mavlink.dialect;
# mavutil's connections decode with whatever module its global ``mavlink`` names, so it is this one
mavlink2: Any  # Any: pymavlink's generated dialect module is untyped (the wire boundary)
mavlink2, PLAN_IDS = load_or_fallback()
mavutil.mavlink = mavlink2
mavutil.current_dialect = mavlink2.__name__.rsplit(".", 1)[-1]

__all__ = ["PLAN_IDS", "Message", "Transport", "mavlink2", "mavutil"]

Message = Any  # Any: a decoded pymavlink message (untyped; fields by the dialect's names)
"""A decoded pymavlink message (``mavlink2.MAVLink_message``); pymavlink ships no usable types."""

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER


@runtime_checkable
class Transport(Protocol):
    """A bidirectional MAVLink message link."""

    def send(self, msg: Message) -> None:
        """Encode and send one message (never blocks for long)."""

    def recv(self, timeout: float) -> Message | None:
        """The next decoded message, or None after ``timeout`` seconds without one."""

    def close(self) -> None:
        """Release the link; further calls are errors."""


class TransportError(Exception):
    """A link that cannot be opened or used (bad URL, port in use, device missing)."""


@dataclass(frozen=True)
class LinkURL:
    """A parsed MAVSDK-style connection URL."""

    scheme: str  # udpin | udpout | tcpout | tcpin | serial
    host: str
    port: int
    device: str = ""
    baud: int = 57600

    def mavutil_device(self) -> str:
        if self.scheme == "serial":
            return self.device
        prefix = {"udpin": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcpin": "tcpin"}[self.scheme]
        return f"{prefix}:{self.host}:{self.port}"

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_url(url: str) -> LinkURL:
    """Parse ``udpin://H:P``, ``udpout://H:P``, ``tcpout://H:P`` (``tcp://`` alias), ``tcpin://H:P``,
    ``serial:///dev/ttyUSB0[:baud]``; raises ValueError naming what is wrong."""
    if "://" not in url:
        raise ValueError(f"connection URL {url!r}: expected scheme://..., e.g. udpin://127.0.0.1:14540")
    scheme, rest = url.split("://", 1)
    scheme = {"tcp": "tcpout", "udp": "udpin"}.get(scheme, scheme)
    if scheme == "serial":
        device, _, baud = rest.rpartition(":") if rest.count(":") else (rest, "", "")
        if not device:
            device, baud = rest, ""
        if not device.startswith("/"):
            raise ValueError(f"connection URL {url!r}: serial device must be an absolute path")
        try:
            return LinkURL("serial", "", 0, device=device, baud=int(baud) if baud else 57600)
        except ValueError:
            raise ValueError(f"connection URL {url!r}: baud rate {baud!r} is not an integer") from None
    if scheme not in ("udpin", "udpout", "tcpout", "tcpin"):
        raise ValueError(
            f"connection URL {url!r}: unknown scheme {scheme!r} (udpin, udpout, tcpout/tcp, tcpin, serial)"
        )
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"connection URL {url!r}: expected HOST:PORT with a port 0..65535")
    return LinkURL(scheme, host or "0.0.0.0", int(port))


class MavutilTransport:
    """A real link through pymavlink's mavutil (UDP listen / send, TCP client / server, serial)."""

    def __init__(
        self,
        url: str,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        signing_key: bytes | None = None,
    ) -> None:
        self.url = parse_url(url)
        try:
            if self.url.scheme == "serial":
                conn = mavutil.mavlink_connection(
                    self.url.device, baud=self.url.baud,
                    source_system=source_system, source_component=source_component,
                )
            else:
                conn = mavutil.mavlink_connection(
                    self.url.mavutil_device(), source_system=source_system,
                    source_component=source_component, autoreconnect=True, retries=1,
                )
        except OSError as exc:
            raise TransportError(f"cannot open {url}: {exc}") from exc
        self._conn: Any = conn  # Any: pymavlink's mavutil connection (untyped)
        self._lock = threading.Lock()
        if signing_key is not None:
            setup_signing(self._conn.mav, signing_key)

    @property
    def local_port(self) -> int:
        """The bound local port (useful with ``udpin://127.0.0.1:0``)."""
        sock = getattr(self._conn, "listen", None) or self._conn.port
        port: int = sock.getsockname()[1]
        return port

    def send(self, msg: Message) -> None:
        # udpin before the peer is known, or a transient socket error: like a lost packet
        with self._lock, contextlib.suppress(OSError):
            self._conn.mav.send(msg)

    def recv(self, timeout: float) -> Message | None:
        deadline = time.monotonic() + timeout
        while True:
            msg = self._conn.recv_msg()
            if msg is not None:
                if msg.get_type() != "BAD_DATA":
                    return msg
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            fd = getattr(self._conn, "fd", None)
            if fd is None:
                time.sleep(min(remaining, 0.005))
            else:
                try:
                    select.select([fd], [], [], min(remaining, 0.05))
                except (OSError, ValueError):
                    time.sleep(min(remaining, 0.005))

    def close(self) -> None:
        self._conn.close()


def setup_signing(mav: Any, key: bytes) -> None:  # Any: pymavlink's MAVLink object (untyped)
    """MAVLink 2 signing on one pymavlink ``MAVLink`` object: sign outgoing, reject unsigned incoming."""
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
    epoch_2015 = 1420070400
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None
    mav.signing.link_id = 0
    mav.signing.timestamp = int((max(time.time(), epoch_2015) - epoch_2015) * 100_000)


class _Pipe:
    """The file half of a memory transport: bytes written go to the peer's queue."""

    def __init__(self, peer_inbox: queue.Queue[bytes]) -> None:
        self.peer_inbox = peer_inbox

    def write(self, data: bytes) -> None:
        self.peer_inbox.put(bytes(data))


class MemoryTransport:
    """One end of an in-process link carrying real MAVLink 2 frames."""

    def __init__(self, inbox: queue.Queue[bytes], outbox: queue.Queue[bytes], system: int, component: int):
        self._inbox = inbox
        self.mav: Any = mavlink2.MAVLink(  # Any: pymavlink's MAVLink object (untyped)
            _Pipe(outbox), srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self._pending: list[Message] = []
        self._lock = threading.Lock()
        self.closed = False

    def send(self, msg: Message) -> None:
        with self._lock:
            self.mav.send(msg)

    def recv(self, timeout: float) -> Message | None:
        deadline = time.monotonic() + timeout
        while not self._pending:
            remaining = deadline - time.monotonic()
            try:
                data = self._inbox.get(timeout=remaining) if remaining > 0 else self._inbox.get_nowait()
            except queue.Empty:
                return None
            msgs = self.mav.parse_buffer(data) or []
            self._pending.extend(m for m in msgs if m.get_type() != "BAD_DATA")
        return self._pending.pop(0)

    def close(self) -> None:
        self.closed = True


class MockTransport:
    """A scripted peer, like httpx.MockTransport: ``handler(sent_message)`` returns the replies.

    For unit tests of GCS code against a hand-written vehicle: every message sent goes through real
    MAVLink 2 encoding to ``handler``; what it returns is what ``recv`` yields next.
    """

    def __init__(self, handler: Callable[[Message], list[Message]], vehicle_ids: tuple[int, int] = (1, 1)) -> None:
        self._gcs, self._vehicle = memory_pair(vehicle_ids=vehicle_ids)
        self._handler = handler

    def send(self, msg: Message) -> None:
        self._gcs.send(msg)
        got = self._vehicle.recv(1.0)
        if got is not None:
            for reply in self._handler(got):
                self._vehicle.send(reply)

    def recv(self, timeout: float) -> Message | None:
        return self._gcs.recv(timeout)

    def close(self) -> None:
        self._gcs.close()
        self._vehicle.close()


def memory_pair(
    gcs_ids: tuple[int, int] = (GCS_SYSTEM_ID, GCS_COMPONENT_ID), vehicle_ids: tuple[int, int] = (1, 1)
) -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-process ends: (GCS end, vehicle end)."""
    a: queue.Queue[bytes] = queue.Queue()
    b: queue.Queue[bytes] = queue.Queue()
    return MemoryTransport(a, b, *gcs_ids), MemoryTransport(b, a, *vehicle_ids)


def open_transport(
    url: str,
    source_system: int = GCS_SYSTEM_ID,
    source_component: int = GCS_COMPONENT_ID,
    signing_key: bytes | None = None,
) -> Transport:
    """Open a real link from a MAVSDK-style URL."""
    return MavutilTransport(url, source_system, source_component, signing_key)
