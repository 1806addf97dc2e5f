"""The mock vehicles' side of the wire: byte ports (UDP, TCP, in-process queues) and a stock pymavlink codec.

Nothing here comes from the GCS: frames are encoded and decoded with pymavlink's own shipped
``ardupilotmega`` dialect (a superset of ``common``), each vehicle with its own ``MAVLink`` object, on
sockets the mock opens itself. The three PX4 plan-id extension fields the shipped dialect lacks
(``MISSION_ACK.opaque_id``, ``MISSION_COUNT.opaque_id``, ``MISSION_CURRENT.mission_id / fence_id /
rally_points_id``, MAVLink 2 extensions, CRC_EXTRA unchanged) are packed by the message classes below.
"""

from __future__ import annotations

import contextlib
import os
import queue
import select
import socket
import struct
import threading
import time
from collections import deque
from typing import Any, Protocol, runtime_checkable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["Codec", "Message", "Port", "QueuePort", "TcpServerPort", "UdpPort", "mavlink", "open_port"]

Message = Any
"""A decoded pymavlink message (the shipped dialect's classes carry no usable types)."""


@runtime_checkable
class Port(Protocol):
    """A link that moves whole chunks of bytes (a UDP datagram, a TCP read, one queued frame)."""

    def write(self, data: bytes) -> None:
        """Send one chunk (never blocks for long; a chunk that cannot go is lost, like on a radio)."""

    def read(self, timeout: float) -> bytes | None:
        """The next chunk, or None after ``timeout`` seconds."""

    def close(self) -> None:
        """Release the link."""


class UdpPort:
    """A UDP socket on 127.0.0.1: ``listen`` binds and answers whoever wrote last; else it sends to ``target``.

    ``keep_first``: the first partner (``target``, or the first to write) is the only one, what others
    send is dropped, as both real SITLs do here (PX4 v1.16's GCS link, ArduCopter as a UDP client:
    ``python -m tests.sitl_mocks.quirks``).
    """

    def __init__(self, listen: int | None = 0, target: tuple[str, int] | None = None, keep_first: bool = False) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if listen is not None:
            self.sock.bind(("127.0.0.1", listen))
        self.sock.setblocking(False)
        self.peer = target
        self.keep_first = keep_first

    @property
    def local_port(self) -> int:
        port: int = self.sock.getsockname()[1]
        return port

    def write(self, data: bytes) -> None:
        if self.peer is not None:
            with contextlib.suppress(OSError):
                self.sock.sendto(data, self.peer)

    def read(self, timeout: float) -> bytes | None:
        try:
            r, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
            if not r:
                return None
            data, addr = self.sock.recvfrom(65535)
        except (BlockingIOError, OSError, ValueError):
            return None
        if self.keep_first and self.peer is not None and addr != self.peer:
            return None  # a second ground station: ignored
        self.peer = addr
        return data

    def close(self) -> None:
        self.sock.close()


class TcpServerPort:
    """A TCP server on 127.0.0.1 for one ground station at a time (like ArduCopter SITL's serial port)."""

    def __init__(self, listen: int = 0) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", listen))
        self.server.listen(1)
        self.server.setblocking(False)
        self.conn: socket.socket | None = None
        self._lock = threading.Lock()

    @property
    def local_port(self) -> int:
        port: int = self.server.getsockname()[1]
        return port

    def write(self, data: bytes) -> None:
        with self._lock:
            conn = self.conn
        if conn is not None:
            try:
                conn.sendall(data)
            except OSError:
                self._drop()

    def _drop(self) -> None:
        with self._lock:
            if self.conn is not None:
                self.conn.close()
            self.conn = None

    def read(self, timeout: float) -> bytes | None:
        with self._lock:
            conn = self.conn
        sock = conn if conn is not None else self.server
        try:
            r, _, _ = select.select([sock], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return None
        if not r:
            return None
        if conn is None:
            try:
                new, _ = self.server.accept()
            except OSError:
                return None
            new.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self.conn = new
            return None
        try:
            data = conn.recv(65535)
        except OSError:
            data = b""
        if not data:
            self._drop()
            return None
        return data

    def close(self) -> None:
        self._drop()
        self.server.close()


class QueuePort:
    """An in-process link: chunks written go to ``outbox``, chunks read come from ``inbox``."""

    def __init__(self, inbox: queue.Queue[bytes], outbox: queue.Queue[bytes]) -> None:
        self.inbox = inbox
        self.outbox = outbox

    def write(self, data: bytes) -> None:
        self.outbox.put(bytes(data))

    def read(self, timeout: float) -> bytes | None:
        try:
            return self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return None

    def close(self) -> None:
        pass


def open_port(kind: str, port: int = 0, target: tuple[str, int] | None = None) -> UdpPort | TcpServerPort:
    """``udpin`` (listen on ``port``), ``udpout`` (send to ``target``) or ``tcpin`` (serve on ``port``)."""
    if kind == "udpin":
        return UdpPort(listen=port)
    if kind == "udpout":
        if target is None:
            raise ValueError("udpout needs a target (host, port)")
        return UdpPort(listen=0, target=target)
    if kind == "tcpin":
        return TcpServerPort(port)
    raise ValueError(f"unknown port kind {kind!r} (udpin, udpout, tcpin)")


class _Sink:
    def __init__(self, port: Port) -> None:
        self.port = port

    def write(self, data: bytes) -> None:
        self.port.write(bytes(data))


class Codec:
    """MAVLink 2 frames over one port with a vehicle's own system / component id (and optional signing)."""

    def __init__(self, port: Port, system_id: int, component_id: int = 1, signing_key: bytes | None = None) -> None:
        codec = mavlink.MAVLink(_Sink(port), srcSystem=system_id, srcComponent=component_id)
        codec.robust_parsing = True  # garbage on the wire is skipped, not raised
        if signing_key is not None:
            sign(codec, signing_key)
        self.port = port
        self.mav: Any = codec
        self._decoded: deque[Message] = deque()
        self._writing = threading.Lock()  # the vehicle's loop and a fault injector may both send

    def send(self, msg: Message) -> None:
        with self._writing:
            self.mav.send(msg)

    def _decode(self, data: bytes) -> None:
        try:
            frames = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        self._decoded.extend(m for m in frames if m.get_type() != "BAD_DATA")

    def recv(self, timeout: float) -> Message | None:
        """The next decoded message, or None after ``timeout`` seconds."""
        end = time.monotonic() + timeout
        while not self._decoded:
            left = end - time.monotonic()
            data = self.port.read(max(0.0, left))
            if data is not None:
                self._decode(data)
            elif left <= 0:
                return None
        return self._decoded.popleft()

    def close(self) -> None:
        self.port.close()


class Looping:
    """A daemon thread running ``self._run()`` until ``stop_loop()`` (the vehicles, the proxy); the class
    sets ``_stop`` (an Event) and ``_thread`` (None) in its constructor."""

    _stop: threading.Event
    _thread: threading.Thread | None

    def _run(self) -> None:
        raise NotImplementedError

    def start_loop(self, name: str) -> None:
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def stop_loop(self, timeout: float) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout)


def sign(mav: Any, key: bytes) -> None:
    """MAVLink 2 signing: sign what goes out, accept only frames signed with ``key``."""
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
    state = mav.signing
    state.secret_key, state.sign_outgoing, state.allow_unsigned_callback, state.link_id = key, True, None, 0
    state.timestamp = max(0, round((time.time() - SIGNING_EPOCH) * 100_000))  # 10 us ticks since 2015


SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC, the MAVLink 2 signing time base


# --------------------------------------------------------------------------------------------------
# PX4's plan ids: MAVLink 2 extension fields of the current common.xml that pymavlink 2.4.50 lacks


def _extended(base: Any, layout: str, wire_order: tuple[str, ...], extensions: tuple[str, ...]) -> Any:
    """A message class of ``base`` with uint32 ``extensions`` appended (positional after the base fields),
    packed with ``layout`` in ``wire_order`` (the base's own CRC_EXTRA: extensions do not change it)."""

    class Extended(base):  # type: ignore[misc]
        def __init__(self, *values: Any) -> None:
            n = len(base.fieldnames)
            super().__init__(*values[:n])
            for name, value in zip(extensions, values[n:], strict=True):
                setattr(self, name, value)
            self._fieldnames = [*base.fieldnames, *extensions]

        def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
            payload = struct.pack(layout, *(getattr(self, f) for f in wire_order))
            data: bytes = self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
            return data

    Extended.__name__ = Extended.__qualname__ = base.__name__.replace("MAVLink_", "").title().replace("_", "")
    return Extended


# MISSION_ACK / MISSION_COUNT with ``opaque_id`` (the id of the plan accepted / being downloaded),
# MISSION_CURRENT with the ids of all three plans
MissionAck = _extended(mavlink.MAVLink_mission_ack_message, "<BBBBI",
                       ("target_system", "target_component", "type", "mission_type", "opaque_id"), ("opaque_id",))
MissionCount = _extended(mavlink.MAVLink_mission_count_message, "<HBBBI",
                         ("count", "target_system", "target_component", "mission_type", "opaque_id"), ("opaque_id",))
MissionCurrent = _extended(mavlink.MAVLink_mission_current_message, "<HHBBIII",
                           ("seq", "total", "mission_state", "mission_mode", "mission_id", "fence_id",
                            "rally_points_id"), ("mission_id", "fence_id", "rally_points_id"))
