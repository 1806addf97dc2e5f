"""One link per vehicle the deployment allows, held by the service, with the vehicle's live state.

A vehicle answers one ground station per link (the mock answers whoever wrote last, PX4 v1.16.0 keeps the
first UDP peer it heard), so the service opens each vehicle's link once: a reader thread folds every
message into the vehicle's ``LiveState`` and hands it to every *tap* (``SharedLink.tap()``: a Transport
of its own for a flight or a pre-flight check, sending on the same link). The link sends the GCS
HEARTBEAT at 1 Hz and asks for the telemetry streams the state needs whenever the vehicle (re)appears.
``VehicleHub`` is the registry (configured vehicles from the settings, plus those registered through
``POST /v1/vehicles``) and implements ``gcs.api.links.VehicleRegistry``.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from gcs.jsontypes import JsonObject
from gcs.mavlink.transport import Message, Transport, TransportError, mavlink2, open_transport
from gcs.settings import ConfiguredVehicle
from gcs.vehicles.state import LiveState

if TYPE_CHECKING:
    from gcs.jobs import UploadFunction
    from gcs.mavlink.upload import VehicleLink
    from gcs.store import VehicleState
    from planner.model import Mission, Plan

log = logging.getLogger("gcs.vehicles")

# (message id, interval µs) asked for with MAV_CMD_SET_MESSAGE_INTERVAL when a vehicle (re)appears:
# GLOBAL_POSITION_INT, MISSION_CURRENT, SYS_STATUS, GPS_RAW_INT, BATTERY_STATUS, HOME_POSITION
STREAMS = ((33, 200_000), (42, 1_000_000), (1, 1_000_000), (24, 1_000_000), (147, 1_000_000), (242, 2_000_000))


class Tap:
    """A Transport over a shared link: sends on it, receives every message the link reads from now on."""

    def __init__(self, link: SharedLink, size: int = 20_000) -> None:
        self._link = link
        self._queue: queue.Queue[Message] = queue.Queue(size)
        self.closed = False

    def put(self, msg: Message) -> None:
        try:
            self._queue.put_nowait(msg)
        except queue.Full:  # a reader that stopped reading loses its oldest message, never the link's
            with contextlib.suppress(queue.Empty):
                self._queue.get_nowait()
            with contextlib.suppress(queue.Full):
                self._queue.put_nowait(msg)

    def send(self, msg: Message) -> None:
        if self.closed:
            raise TransportError("tap closed")
        self._link.send(msg)

    def recv(self, timeout: float) -> Message | None:
        try:
            return self._queue.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def close(self) -> None:
        self.closed = True
        self._link.untap(self)


@dataclass(frozen=True)
class VehicleEntry:
    """A vehicle the service may talk to: its name, link and where it was made known."""

    name: str
    spec: ConfiguredVehicle
    source: str  # "settings" | "registered"


class SharedLink:
    """The service's one link to one vehicle: reader thread, GCS heartbeat, stream requests, taps."""

    def __init__(self, entry: VehicleEntry, lost_after: float = 3.0, on_change: Callable[[], None] | None = None,
                 signing_key: bytes | None = None,
                 opener: Callable[[str, bytes | None], Transport] | None = None) -> None:
        self.entry = entry
        self.lost_after = lost_after
        self.state = LiveState(entry.spec.system_id)
        self.error: str | None = None
        self.opened_at: float | None = None
        self._on_change = on_change or (lambda: None)
        self._signing_key = signing_key
        self._open = opener or (lambda url, key: open_transport(url, signing_key=key))
        self._transport: Transport | None = None
        self._send_lock = threading.Lock()
        self._taps: list[Tap] = []
        self._taps_lock = threading.Lock()
        self._stop = threading.Event()
        self._held = threading.Event()  # released to another user of the link (an upload job)
        self._released = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"vehicle-{entry.name}", daemon=True)
        self._was_connected = False
        self.lock = threading.RLock()  # guards ``state`` for readers

    def start(self) -> SharedLink:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)

    @property
    def connected(self) -> bool:
        with self.lock:
            return self.state.connected(time.time(), self.lost_after)

    def snapshot(self) -> LiveState:
        with self.lock:
            return LiveState(**{**self.state.__dict__, "reached": list(self.state.reached)})

    def tap(self) -> Tap:
        t = Tap(self)
        with self._taps_lock:
            self._taps.append(t)
        return t

    def untap(self, tap: Tap) -> None:
        with self._taps_lock, contextlib.suppress(ValueError):
            self._taps.remove(tap)

    def send(self, msg: Message) -> None:
        with self._send_lock:
            if self._transport is None:
                raise TransportError(f"{self.entry.name}: link not open ({self.error or 'opening'})")
            self._transport.send(msg)

    @contextlib.contextmanager
    def released(self, timeout: float = 5.0) -> Iterator[None]:
        """Close the link while another part of the GCS opens the vehicle itself (an upload), then reopen."""
        self._released.clear()
        self._held.set()
        self._released.wait(timeout)
        try:
            yield
        finally:
            self._held.clear()

    def _ask_streams(self) -> None:
        for msg_id, interval in STREAMS:
            self.send(mavlink2.MAVLink_command_long_message(
                self.entry.spec.system_id, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval,
                0, 0, 0, 0, 0))
        for msg_id in (148, 242):  # AUTOPILOT_VERSION, HOME_POSITION once now
            self.send(mavlink2.MAVLink_command_long_message(
                self.entry.spec.system_id, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0))

    def _close(self) -> None:
        with self._send_lock:
            if self._transport is not None:
                with contextlib.suppress(Exception):
                    self._transport.close()
                self._transport = None

    def _run(self) -> None:
        """The reader thread: (re)open the link, keep the vehicle talking, hand every message on."""
        due = _Due()
        while not self._stop.is_set():
            if self._held.is_set():
                self._close()
                self._released.set()
                time.sleep(0.05)
                continue
            if self._transport is None and not self._reopen():
                continue
            try:
                self._keep_talking(due, time.time())
                tr = self._transport
                msg = tr.recv(0.1) if tr is not None else None
            except (TransportError, OSError) as exc:
                self.error = f"link error: {exc}"
                self._close()
                continue
            if msg is not None:
                self._dispatch(msg)
        self._close()

    def _reopen(self) -> bool:
        """Open the link; when it cannot be opened, say why and wait 2 s (False)."""
        try:
            tr = self._open(self.entry.spec.url, self._signing_key)
        except (TransportError, OSError, ValueError) as exc:
            self.error = f"cannot open {self.entry.spec.url}: {exc}"
            self._on_change()
            self._stop.wait(2.0)
            return False
        with self._send_lock:
            self._transport = tr
        self.error, self.opened_at = None, time.time()
        return True

    def _keep_talking(self, due: _Due, now: float) -> None:
        """The GCS heartbeat each second; the streams asked for on connecting and every 10 s; home until known."""
        if now >= due.beat:
            due.beat = now + 1.0
            self.send(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))
        connected = self.connected
        if connected and (not self._was_connected or now >= due.ask):
            due.ask = now + 10.0  # again now and then: a rebooted vehicle forgets what it was asked
            self._ask_streams()
        elif connected and self.state.home is None and now >= due.home:
            due.home = now + 1.0  # a vehicle without a fix yet has no home: ask until it has one
            self.send(mavlink2.MAVLink_command_long_message(
                self.entry.spec.system_id, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0))
        if self._was_connected != connected:
            self._was_connected = connected
            self._on_change()

    def _dispatch(self, msg: Message) -> None:
        """A received message into the live state and to every tap; listeners told when the state changed."""
        with self.lock:
            changed = self.state.apply(msg, time.time())
        with self._taps_lock:
            taps = list(self._taps)
        for t in taps:
            t.put(msg)
        if changed:
            self._on_change()


@dataclass
class _Due:
    """When the reader thread next sends a heartbeat, asks for the streams, asks for home (time.time())."""

    beat: float = 0.0
    ask: float = 0.0
    home: float = 0.0


class VehicleHub:
    """The deployment's vehicles (settings + registered) and their shared links; a VehicleRegistry."""

    def __init__(self, configured: Mapping[str, ConfiguredVehicle], signing_keys: Mapping[str, str] | None = None,
                 lost_after: float = 3.0,
                 opener: Callable[[str, bytes | None], Transport] | None = None) -> None:
        self._entries: dict[str, VehicleEntry] = {n: VehicleEntry(n, v, "settings") for n, v in configured.items()}
        self._links: dict[str, SharedLink] = {}
        self._keys = dict(signing_keys or {})
        self.lost_after = lost_after
        self._opener = opener
        self._lock = threading.RLock()
        self.version = 0  # bumped on every change a client would see (the event streams poll it)
        self._changed = threading.Condition()
        self._started = False

    # -- VehicleRegistry --
    def get(self, name: str) -> ConfiguredVehicle | None:
        """The vehicle's link; an autopilot left unconfigured is the one its HEARTBEAT names (once heard)."""
        e = self._entries.get(name)
        if e is None:
            return None
        link = self._links.get(name)
        heard = link.snapshot().autopilot if link is not None and e.spec.autopilot is None else None
        return e.spec.model_copy(update={"autopilot": heard}) if heard else e.spec

    def by_url(self, url: str) -> ConfiguredVehicle | None:
        name = self.name_of_url(url)
        return self.get(name) if name is not None else None

    def names(self) -> list[str]:
        return sorted(self._entries)

    # -- the registry's own --
    def entries(self) -> list[VehicleEntry]:
        return [self._entries[n] for n in self.names()]

    def entry(self, name: str) -> VehicleEntry | None:
        return self._entries.get(name)

    def name_of_url(self, url: str) -> str | None:
        return next((n for n, e in list(self._entries.items()) if e.spec.url == url), None)

    def register(self, name: str, spec: ConfiguredVehicle) -> VehicleEntry:
        with self._lock:
            entry = VehicleEntry(name, spec, "registered")
            self._entries[name] = entry
            if self._started:
                self._open(entry)
        self._bump()
        return entry

    def start(self) -> None:
        with self._lock:
            self._started = True
            for e in self._entries.values():
                self._open(e)

    def stop(self) -> None:
        with self._lock:
            links, self._links = list(self._links.values()), {}
            self._started = False
        for link in links:
            link.stop()

    def link(self, name: str) -> SharedLink | None:
        with self._lock:
            if name not in self._links and name in self._entries and self._started:
                self._open(self._entries[name])
            return self._links.get(name)

    def _open(self, entry: VehicleEntry) -> None:
        if entry.name in self._links:
            return
        key = self._keys.get(entry.spec.signing_key) if entry.spec.signing_key else None
        self._links[entry.name] = SharedLink(entry, self.lost_after, self._bump,
                                             bytes.fromhex(key) if key else None, self._opener).start()

    def _bump(self) -> None:
        with self._changed:
            self.version += 1
            self._changed.notify_all()

    def wait_change(self, version: int, timeout: float) -> int:
        """Block until the version moves past ``version`` (or ``timeout``); returns the current version."""
        with self._changed:
            self._changed.wait_for(lambda: self.version != version, timeout)
            return self.version

    @contextlib.contextmanager
    def released(self, urls: list[str]) -> Iterator[None]:
        """The links of these URLs closed while another part of the GCS opens them itself (an upload job)."""
        with contextlib.ExitStack() as stack:
            for url in urls:
                name = self.name_of_url(url)
                link = self._links.get(name) if name else None
                if link is not None:
                    stack.enter_context(link.released())
            yield

    def releasing(self, upload: UploadFunction) -> UploadFunction:
        """An upload function that runs with the hub's links of its vehicles closed: the upload opens each
        vehicle itself, and a vehicle answers one ground station per link."""

        def run(plan: Plan, mission: Mission, vehicles: Mapping[str, VehicleLink],
                on_vehicle: Callable[[str, VehicleState], None]) -> Mapping[str, VehicleState]:
            with self.released([v.url for v in vehicles.values()]):
                return upload(plan, mission, vehicles, on_vehicle)

        return run

    def describe(self, name: str) -> JsonObject:
        """One vehicle as the API shows it: its link and its live state."""
        e = self._entries[name]
        link = self._links.get(name)
        state = link.snapshot() if link else LiveState(e.spec.system_id)
        now = time.time()
        connected = state.connected(now, self.lost_after)
        if link is None:
            status = "closed"
        elif connected:
            status = "connected"
        elif state.last_heartbeat is not None:
            status = "lost"
        else:
            status = "waiting"
        return {
            "name": name, "url": e.spec.url, "system_id": e.spec.system_id, "source": e.source,
            "autopilot": e.spec.autopilot or state.autopilot,
            "autopilot_source": "configured" if e.spec.autopilot else ("heartbeat" if state.autopilot else None),
            "status": status, "link_error": link.error if link else None,
            "seconds_since_heartbeat": None if state.last_heartbeat is None else round(now - state.last_heartbeat, 2),
            "state": {k: v for k, v in state.as_dict().items() if k not in ("system_id", "last_heartbeat")},
        }
