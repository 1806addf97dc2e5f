"""The GCS side of the MAVLink mission protocol (upload, download, clear, set current) and a few commands.

Follows https://mavlink.io/en/services/mission.html: timeouts and out-of-sequence messages are not
errors (re-send and keep going, up to ``retries`` times without progress), a MISSION_ACK with an
error code ends the transfer and leaves the vehicle's old plan in place. Every wait filters on the
target system id, so several vehicles can share nothing but the process.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from gcs.mavlink.items import MissionItem, MissionType
from gcs.mavlink.transport import Message, Transport, mavlink2

Progress = Callable[[int, int], None]
"""``progress(done, total)`` items of the current transfer."""

MAV_RESULT_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_DENIED = 14
MAV_MISSION_OPERATION_CANCELLED = 15

# MAV_MISSION_RESULT -> a sentence an operator can act on.
MISSION_RESULT_TEXT: dict[int, str] = {
    0: "accepted",
    1: "generic error / not accepting mission commands now",
    2: "coordinate frame not supported",
    3: "command not supported",
    4: "mission too large for the vehicle (no space)",
    5: "a parameter is invalid",
    6: "param1 is invalid",
    7: "param2 is invalid",
    8: "param3 is invalid",
    9: "param4 is invalid",
    10: "x / latitude (param5) is invalid",
    11: "y / longitude (param6) is invalid",
    12: "z / altitude (param7) is invalid",
    13: "item received out of sequence",
    14: "vehicle denies mission commands from this GCS",
    15: "operation cancelled",
}


# MAV_PARAM_TYPE values used here
PARAM_TYPE_INT8 = 2
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9
_INT_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def float32(value: float) -> float:
    """``value`` as the float32 that PARAM_SET / PARAM_VALUE carry."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    """The param_value field for ``value``: a float, or an integer cast (ArduPilot) or bit-copied (PX4)."""
    if param_type not in _INT_TYPES:
        return float32(value)
    if not bytewise:
        return float(round(value))
    raw = struct.pack(_INT_TYPES[param_type], round(value)).ljust(4, b"\0")
    return float(struct.unpack("<f", raw)[0])


def decode_param(field: float, param_type: int, bytewise: bool) -> float:
    """The value a PARAM_VALUE's param_value field stands for (inverse of ``encode_param``)."""
    if param_type not in _INT_TYPES:
        return float32(field)
    if not bytewise:
        return float(round(field)) if math.isfinite(field) else field
    fmt = _INT_TYPES[param_type]
    return float(struct.unpack(fmt, struct.pack("<f", field)[:struct.calcsize(fmt)])[0])


def _any(msg: Message) -> bool:
    return True


def _seq_is(seq: int) -> Callable[[Message], bool]:
    def accept(msg: Message) -> bool:
        return bool(msg.seq == seq)
    return accept


class FailureKind(Enum):
    """Why a transfer failed."""

    TIMEOUT = "timeout"
    NACK = "nack"
    CANCELLED = "cancelled"
    LINK = "link"
    MISMATCH = "mismatch"
    TOO_LARGE = "too-large"
    REFUSED = "refused"  # a parameter the vehicle answered with another value


class MissionProtocolError(Exception):
    """A failed transfer: the kind, the MAV_MISSION_RESULT when the vehicle sent one, and the reason."""

    def __init__(self, kind: FailureKind, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.code = code


@dataclass(frozen=True)
class LinkTiming:
    """Per-link protocol timing; the defaults are the spec's recommended values."""

    timeout: float = 1.5
    item_timeout: float = 0.25
    retries: int = 5
    # seconds to keep asking while the vehicle answers MAV_MISSION_DENIED: ArduPilot denies every
    # download (and other GCSs' uploads) while an upload session is open, which a duplicated or
    # abandoned MISSION_COUNT leaves open until its 8 s upload timeout
    busy_timeout: float = 10.0

    def __post_init__(self) -> None:
        if self.timeout <= 0 or self.item_timeout <= 0 or self.busy_timeout < 0:
            raise ValueError("timeouts must be positive seconds")
        if self.retries < 0:
            raise ValueError("retries must be >= 0")


def nack_error(code: int, mission_type: int, during: str) -> MissionProtocolError:
    text = MISSION_RESULT_TEXT.get(code, f"unknown MAV_MISSION_RESULT {code}")
    kind = FailureKind.TOO_LARGE if code == 4 else FailureKind.NACK
    name = MissionType(mission_type).name.lower() if mission_type in (0, 1, 2) else str(mission_type)
    return MissionProtocolError(kind, f"vehicle refused the {name} {during}: {text} (code {code})", code)


@dataclass
class _Upload:
    """Where one upload transfer is: what was sent last, how far the vehicle has asked, what it refused."""

    items: list[MissionItem]
    mission_type: int
    count_msg: Message
    last_sent: Message = None
    highest: int = -1  # highest seq sent so far
    retries: int = 0
    busy: float | None = None  # when the vehicle first said DENIED: the end of the wait for it
    pending: int | None = None  # a refusal received mid-transfer, not yet confirmed by silence
    pending_waits: int = 0

    def __post_init__(self) -> None:
        self.last_sent = self.count_msg

    def on_silence(self, t: LinkTiming) -> Message:
        """No answer in time: the message to send again (raises once the retries or a refusal are final)."""
        if self.pending is not None:
            self.pending_waits += 1
            if self.pending_waits > 2:  # the refusal was meant: the vehicle asks for nothing more
                raise nack_error(self.pending, self.mission_type, "upload")
        self.retries += 1
        if self.retries > t.retries:
            what = "MISSION_COUNT" if self.highest < 0 else f"item {self.highest}"
            raise MissionProtocolError(FailureKind.TIMEOUT, f"no answer to {what} after {t.retries} retries")
        return self.last_sent


class MissionClient:
    """Mission-protocol transfers with one vehicle over one transport (not thread-safe: one at a time)."""

    def __init__(
        self,
        transport: Transport,
        target_system: int,
        target_component: int = 1,
        timing: LinkTiming | None = None,
        cancel: threading.Event | None = None,
        source_system: int = 255,
    ) -> None:
        self.transport = transport
        self.target_system = target_system
        self.target_component = target_component
        self.timing = timing or LinkTiming()
        self.cancel = cancel or threading.Event()
        self.source_system = source_system
        self.last_heartbeat: Message | None = None
        self.last_opaque_id: int | None = None  # plan id in the last accepted upload's MISSION_ACK
        self.last_count_opaque_id: int | None = None  # plan id in the last download's MISSION_COUNT

    # ---------------------------------------------------------------------------------------
    # plumbing

    def _send(self, msg: Message) -> None:
        self.transport.send(msg)

    def _check_cancel(self, mission_type: int | None = None) -> None:
        if self.cancel.is_set():
            if mission_type is not None:
                self._send(mavlink2.MAVLink_mission_ack_message(
                    self.target_system, self.target_component, 15, mission_type))
            raise MissionProtocolError(FailureKind.CANCELLED, "cancelled by the operator")

    def _from_target(self, msg: Message) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        target = getattr(msg, "target_system", None)
        return target is None or target in (0, self.source_system)

    def next_message(self, types: frozenset[str], timeout: float) -> Message | None:
        """The next message of one of ``types`` from the target vehicle, or None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.transport.recv(min(remaining, 0.1))
            if msg is None:
                if self.cancel.is_set():
                    return None
                continue
            if msg.get_srcSystem() == self.target_system and msg.get_type() == "HEARTBEAT":
                self.last_heartbeat = msg
            if msg.get_type() in types and self._from_target(msg):
                return msg

    def wait_heartbeat(self, timeout: float = 10.0, ready: bool = True) -> Message:
        """Wait for the vehicle's heartbeat; with ``ready``, one that says it has finished booting.

        A real ArduCopter refuses uploads with NO_SPACE until it has booted (facts sheet section 7),
        so uploads wait while the vehicle reports MAV_STATE_BOOT (MAVSDK's vehicle side always says
        UNINIT, so that one counts as ready).
        """
        deadline = time.monotonic() + timeout
        next_beat = 0.0
        while True:
            self._check_cancel()
            if time.monotonic() >= next_beat:  # a udpin vehicle learns our address from this
                next_beat = time.monotonic() + 0.5
                self.send_heartbeat()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise MissionProtocolError(
                    FailureKind.LINK,
                    f"no {'ready ' if ready else ''}heartbeat from system {self.target_system} in {timeout:g} s",
                )
            msg = self.next_message(frozenset({"HEARTBEAT"}), min(remaining, 0.5))
            if msg is None:
                continue
            if msg.type == mavlink2.MAV_TYPE_GCS:
                continue
            if not ready or msg.system_status != mavlink2.MAV_STATE_BOOT:
                return msg

    def send_heartbeat(self) -> None:
        """The GCS's own HEARTBEAT (MAV_TYPE_GCS)."""
        self._send(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))

    # ---------------------------------------------------------------------------------------
    # transfers

    def upload(self, items: list[MissionItem], mission_type: int = MissionType.MISSION,
               progress: Progress | None = None) -> int | None:
        """Upload a whole plan of one type; returns the vehicle's new plan id when it sends one."""
        count_msg = mavlink2.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(items), mission_type)
        self._send(count_msg)
        up = _Upload(items, mission_type, count_msg)
        types = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"})
        while True:
            self._check_cancel(mission_type)
            msg = self.next_message(types, self.timing.timeout if up.highest < 0 else self.timing.item_timeout)
            if msg is None:
                self._check_cancel(mission_type)
                self._send(up.on_silence(self.timing))
            elif getattr(msg, "mission_type", 0) != mission_type:
                continue
            elif msg.get_type() == "MISSION_ACK":
                if self._on_upload_ack(up, msg, progress):
                    return self.last_opaque_id
            else:
                self._send_requested(up, msg.seq, progress)

    def _on_upload_ack(self, up: _Upload, msg: Message, progress: Progress | None) -> bool:
        """A MISSION_ACK during an upload: True when it completes the transfer; raises when it refuses it."""
        n = len(up.items)
        if msg.type == 0:
            if up.highest == n - 1:  # an early ACCEPTED is a stale echo of an earlier transfer
                if progress:
                    progress(n, n)
                self.last_opaque_id = getattr(msg, "opaque_id", None)
                return True
            return False
        if msg.type == MAV_MISSION_INVALID_SEQUENCE:
            # ArduPilot answers a duplicated or late item this way and keeps the transfer open, asking
            # again for the item it needs: a hint, not the end (PX4 aborts, and the missing requests then
            # end the transfer by timeout)
            return False
        if msg.type in (MAV_MISSION_DENIED, MAV_MISSION_ERROR) and up.highest < 0 and self._busy(up.busy):
            # DENIED: ArduPilot busy with another session; ERROR before any request: PX4 busy (a download
            # still open, "IGN MISSION_COUNT: Busy"). Nothing was written: ask again.
            up.busy = up.busy or time.monotonic() + self.timing.busy_timeout
            time.sleep(self.timing.item_timeout)  # the vehicle is in another session: ask again shortly
            self._send(up.count_msg)
            return False
        if up.highest >= 0 and up.pending is None:
            # MISSION_ACKs carry no transfer id: ArduPilot answers a stray request of an earlier download
            # (one the link delayed or duplicated) with MISSION_ACK ERROR while this upload goes on. The
            # refusal stands only if the vehicle then asks for nothing more.
            up.pending, up.pending_waits = msg.type, 0
            return False
        raise nack_error(msg.type, up.mission_type, "upload")

    def _send_requested(self, up: _Upload, seq: int, progress: Progress | None) -> None:
        """Answer a MISSION_REQUEST(_INT) with the item it asks for (an out-of-sequence one is ignored)."""
        up.pending = None
        n = len(up.items)
        if seq >= n or seq > up.highest + 1:
            return  # out of sequence: the vehicle will ask again for what it needs
        if seq == up.highest + 1:
            up.highest = seq
            up.retries = 0
            if progress:
                progress(seq, n)
        up.last_sent = up.items[seq].renumbered(seq).to_message(self.target_system, self.target_component)
        up.last_sent.mission_type = up.mission_type
        self._send(up.last_sent)

    def download(self, mission_type: int = MissionType.MISSION,
                 progress: Progress | None = None, restarts: int = 2) -> list[MissionItem]:
        """Read a whole plan of one type back from the vehicle.

        A read changes nothing, so a failed one starts over from MISSION_REQUEST_LIST (up to ``restarts``
        times): PX4 v1.16 aborts a download with MISSION_ACK ERROR when a request arrives out of order
        (a duplicated or late one on a lossy link) and then ignores further requests until a new list
        request; a late acknowledgement of an earlier transfer (they carry no id) can also end a read.
        """
        for attempt in range(restarts + 1):
            try:
                return self._download_once(mission_type, progress)
            except MissionProtocolError as exc:
                if exc.kind is FailureKind.CANCELLED or attempt == restarts:
                    raise
        raise AssertionError("unreachable")

    def _download_once(self, mission_type: int, progress: Progress | None) -> list[MissionItem]:
        t = self.timing
        request = mavlink2.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, mission_type)
        count = self._await(request, frozenset({"MISSION_COUNT"}), mission_type, t.timeout,
                            _any, "MISSION_REQUEST_LIST")
        n = int(count.count)
        self.last_count_opaque_id = getattr(count, "opaque_id", None)
        items: list[MissionItem] = []
        for seq in range(n):
            req = mavlink2.MAVLink_mission_request_int_message(
                self.target_system, self.target_component, seq, mission_type)
            got = self._await(req, frozenset({"MISSION_ITEM_INT", "MISSION_ITEM"}), mission_type,
                              t.item_timeout, _seq_is(seq), f"request for item {seq}")
            items.append(MissionItem.from_message(got))
            if progress:
                progress(seq + 1, n)
        for _ in range(2):  # twice: a lost final ACK keeps PX4 in its download state (busy) for 5 s
            self._send(mavlink2.MAVLink_mission_ack_message(
                self.target_system, self.target_component, 0, mission_type))
        return items

    def _await(self, request: Message, types: frozenset[str], mission_type: int, timeout: float,
               accept: Callable[[Message], bool], what: str) -> Message:
        """Send ``request`` and re-send it on each timeout until an acceptable answer arrives."""
        self._send(request)
        busy: float | None = None
        attempt = 0
        while attempt <= self.timing.retries:
            attempt += 1
            deadline = time.monotonic() + timeout
            while True:
                self._check_cancel(mission_type)
                msg = self.next_message(types | {"MISSION_ACK"}, max(0.0, deadline - time.monotonic()))
                if msg is None:
                    break
                if getattr(msg, "mission_type", 0) != mission_type:
                    continue
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == MAV_MISSION_DENIED and "MISSION_ACK" not in types and self._busy(busy):
                        busy = busy or time.monotonic() + self.timing.busy_timeout
                        attempt -= 1  # a busy vehicle answered: not a loss (bounded by busy_timeout)
                        time.sleep(self.timing.item_timeout)
                        break
                    if msg.type == MAV_MISSION_OPERATION_CANCELLED and "MISSION_ACK" not in types:
                        continue  # ArduPilot closing an abandoned upload session (its 8 s timeout), not this
                    if msg.type != 0 and "MISSION_ACK" not in types:
                        raise nack_error(msg.type, mission_type, "download")
                    if "MISSION_ACK" not in types:
                        continue
                if accept(msg):
                    return msg
            self._check_cancel(mission_type)
            self._send(request)
        raise MissionProtocolError(FailureKind.TIMEOUT, f"no answer to {what} after {self.timing.retries} retries")

    def _busy(self, since: float | None) -> bool:
        """Whether a MAV_MISSION_DENIED still counts as 'busy, ask again' (within ``busy_timeout``)."""
        return since is None or time.monotonic() < since

    def clear(self, mission_type: int = MissionType.MISSION) -> None:
        """Delete the vehicle's plan of one type (255 = all types)."""
        msg = mavlink2.MAVLink_mission_clear_all_message(self.target_system, self.target_component, mission_type)
        ack = self._await(msg, frozenset({"MISSION_ACK"}), mission_type, self.timing.timeout,
                          _any, "MISSION_CLEAR_ALL")
        if ack.type != 0:
            raise nack_error(ack.type, mission_type, "clear")

    def command(self, command: int, *params: float, timeout: float | None = None, retries: int | None = None) -> int:
        """COMMAND_LONG with retries (confirmation counter); returns the MAV_RESULT."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        for confirmation in range(1 + (self.timing.retries if retries is None else retries)):
            self._check_cancel()
            self._send(mavlink2.MAVLink_command_long_message(
                self.target_system, self.target_component, command, confirmation, *p))
            deadline = time.monotonic() + (timeout or self.timing.timeout)
            while True:
                ack = self.next_message(frozenset({"COMMAND_ACK"}), max(0.0, deadline - time.monotonic()))
                if ack is None:
                    break
                if ack.command == command:
                    result: int = ack.result
                    return result
        raise MissionProtocolError(FailureKind.TIMEOUT, f"no COMMAND_ACK for command {command}")

    def read_home(self, timeout: float | None = None) -> tuple[float, float, float] | None:
        """The vehicle's HOME_POSITION (lat, lon degrees, AMSL metres), asked for with MAV_CMD_REQUEST_MESSAGE
        (then the older MAV_CMD_GET_HOME_POSITION); None when it reports none (no home set yet, or no answer)."""
        wait = timeout or self.timing.timeout
        for command, params in ((mavlink2.MAV_CMD_REQUEST_MESSAGE, (float(mavlink2.MAVLINK_MSG_ID_HOME_POSITION),)),
                                (mavlink2.MAV_CMD_GET_HOME_POSITION, ())):
            for _ in range(1 + self.timing.retries):
                self._check_cancel()
                self._send(mavlink2.MAVLink_command_long_message(
                    self.target_system, self.target_component, command, 0, *[*params, 0, 0, 0, 0, 0, 0, 0][:7]))
                deadline = time.monotonic() + wait
                refused = False
                while True:
                    msg = self.next_message(frozenset({"HOME_POSITION", "COMMAND_ACK"}),
                                            max(0.0, deadline - time.monotonic()))
                    if msg is None:
                        break
                    if msg.get_type() == "HOME_POSITION":
                        return msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0
                    if msg.command == command and msg.result not in (MAV_RESULT_ACCEPTED, 5):  # 5: in progress
                        refused = True  # unsupported / denied (no home yet): try the other command
                        break
                if refused:
                    break
        return None

    def set_current(self, seq: int) -> None:
        """Make ``seq`` the current mission item (MAV_CMD_DO_SET_MISSION_CURRENT).

        PX4 v1.16.0 SITL answers that command UNSUPPORTED (recorded, tests/data/conformance/px4.json) but
        takes the MISSION_SET_CURRENT message, confirmed by a MISSION_CURRENT with the new seq.
        """
        result = self.command(mavlink2.MAV_CMD_DO_SET_MISSION_CURRENT, float(seq))
        if result == 3:  # MAV_RESULT_UNSUPPORTED
            for _ in range(self.timing.retries + 1):
                self._send(mavlink2.MAVLink_mission_set_current_message(self.target_system, self.target_component,
                                                                        seq))
                deadline = time.monotonic() + self.timing.timeout
                while (left := deadline - time.monotonic()) > 0:
                    cur = self.next_message(frozenset({"MISSION_CURRENT"}), left)
                    if cur is not None and cur.seq == seq:
                        return
        if result != MAV_RESULT_ACCEPTED:
            raise MissionProtocolError(FailureKind.NACK, f"vehicle refused to set the current item to {seq}"
                                       f" (MAV_RESULT {result})", result)

    # ---------------------------------------------------------------------------------------
    # parameters (https://mavlink.io/en/services/parameter.html)

    def _param_exchange(self, request: Message, name: str, what: str) -> Message:
        """Send ``request`` until a PARAM_VALUE for ``name`` arrives (re-sent after ``timeout``, ``retries`` times)."""
        for _ in range(self.timing.retries + 1):
            self._check_cancel()
            self._send(request)
            deadline = time.monotonic() + self.timing.timeout
            while True:
                msg = self.next_message(frozenset({"PARAM_VALUE"}), max(0.0, deadline - time.monotonic()))
                if msg is None:
                    break
                if msg.param_id == name:
                    return msg
        self._check_cancel()
        raise MissionProtocolError(FailureKind.TIMEOUT,
                                   f"no PARAM_VALUE for {name} after {what} ({self.timing.retries} retries)")

    def read_param(self, name: str, bytewise: bool = False) -> tuple[float, int]:
        """PARAM_REQUEST_READ by name: the vehicle's value and its MAV_PARAM_TYPE."""
        request = mavlink2.MAVLink_param_request_read_message(
            self.target_system, self.target_component, name.encode("ascii"), -1)
        msg = self._param_exchange(request, name, "PARAM_REQUEST_READ")
        return decode_param(msg.param_value, msg.param_type, bytewise), int(msg.param_type)

    def set_param(self, name: str, value: float, param_type: int = PARAM_TYPE_REAL32, bytewise: bool = False) -> float:
        """PARAM_SET confirmed by the PARAM_VALUE the vehicle broadcasts back; returns the confirmed value.

        The spec: the vehicle answers every PARAM_SET with its current value, whether it took the new one
        or not, and a GCS without an answer re-sends. The comparison is on float32 (integers exactly).
        A different answer is read once more (a stale broadcast can precede the answer) before it counts
        as refused (``FailureKind.REFUSED``); no answer after ``retries`` re-sends is a TIMEOUT.
        """
        want = decode_param(encode_param(value, param_type, bytewise), param_type, bytewise)
        request = mavlink2.MAVLink_param_set_message(
            self.target_system, self.target_component, name.encode("ascii"),
            encode_param(value, param_type, bytewise), param_type)
        msg = self._param_exchange(request, name, "PARAM_SET")
        got = decode_param(msg.param_value, msg.param_type, bytewise)
        if got == want:
            return got
        got, _ = self.read_param(name, bytewise)
        if got == want:
            return got
        raise MissionProtocolError(FailureKind.REFUSED,
                                   f"vehicle kept {name} = {got:g} instead of {want:g} (parameter not set)")
