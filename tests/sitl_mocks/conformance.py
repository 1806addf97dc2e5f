"""Scripted MAVLink exchanges for the conformance suite: the same script against a mock or a real SITL.

The script plays a ground station with raw pymavlink messages (no GCS code: what is checked is the
vehicle, not our link) and writes down, step by step, what the vehicle answered, with the fields that
a ground station relies on. ``compare`` then puts a mock's transcript beside a recorded one from the
real autopilot field by field. Fields that cannot agree between two runs (parameter counts, plan-id
values, time stamps, noise) are left out of the records, and the record says so where it matters.
"""

from __future__ import annotations

import functools
import math
import os
import socket
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pymap3d

os.environ.setdefault("MAVLINK20", "1")

from gcs.mavlink.dialect import load_or_fallback  # message definitions only (plan-id fields decoded)

_DIALECT, _ = load_or_fallback()
Record = dict[str, Any]
Message = Any

GCS_SYSTEM, GCS_COMPONENT = 255, 190


def f32(value: float) -> float | str:
    """A float32 wire value as JSON can hold it (NaN as a string)."""
    v = float(struct.unpack("<f", struct.pack("<f", value))[0])
    return "NaN" if math.isnan(v) else round(v, 5)


class Station:
    """A raw ground-station end on UDP: listens on ``port`` (the vehicle sends to it) or sends to ``peer``."""

    def __init__(self, listen_port: int = 0, peer: tuple[str, int] | None = None, speedup: float = 1.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", listen_port))
        self.sock.setblocking(False)
        self.peer = peer
        self.speedup = speedup
        self.mav: Any = _DIALECT.MAVLink(self, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.mav.robust_parsing = True
        self.pending: list[Message] = []
        self.target = (1, 1)
        self.heartbeat: Message | None = None
        self.texts: list[tuple[float, str]] = []
        self.seen: list[Message] = []  # every message, for the flight records
        self.keep_seen = False

    def write(self, data: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(data), self.peer)

    def send(self, msg: Message) -> None:
        self.mav.send(msg)

    def _pump(self, timeout: float) -> None:
        import select

        r, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        if not r:
            return
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            if self.peer is None:
                self.peer = addr
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.heartbeat = m
                    self.target = (m.get_srcSystem(), 1)
                if m.get_type() == "STATUSTEXT":
                    self.texts.append((time.monotonic(), m.text))
                if self.keep_seen:
                    self.seen.append(m)
                self.pending.append(m)

    def recv(self, types: set[str], timeout: float, where: Callable[[Message], bool] | None = None) -> Message | None:
        """The next message of one of ``types`` (others are dropped), or None after ``timeout`` wall seconds."""
        deadline = time.monotonic() + timeout
        while True:
            while self.pending:
                m = self.pending.pop(0)
                if m.get_type() in types and (where is None or where(m)):
                    return m
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._pump(min(left, 0.05))

    def drain(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            self.pending.clear()
            left = end - time.monotonic()
            if left <= 0:
                self._pump(0.0)
                self.pending.clear()
                return
            self._pump(min(left, 0.05))

    def close(self) -> None:
        self.sock.close()


@dataclass(frozen=True)
class Item:
    """One MISSION_ITEM_INT as the script sends it."""

    frame: int
    command: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1


def _item_record(m: Message) -> Record:
    legacy = m.get_type() == "MISSION_ITEM"
    return {"msg": m.get_type(), "seq": m.seq, "frame": m.frame, "command": m.command, "current": m.current,
            "autocontinue": m.autocontinue, "params": [f32(m.param1), f32(m.param2), f32(m.param3), f32(m.param4)],
            "x": round(m.x * 1e7) if legacy else m.x, "y": round(m.y * 1e7) if legacy else m.y, "z": f32(m.z),
            "mission_type": m.mission_type}


def _ack_record(m: Message | None) -> Record:
    if m is None:
        return {"ack": None}
    return {"ack": m.type, "mission_type": m.mission_type, "has_plan_id": bool(getattr(m, "opaque_id", 0))}


class Script:
    """The conformance exchanges for one autopilot against one vehicle (``st`` already hears it)."""

    def __init__(self, st: Station, autopilot: str, home: tuple[float, float, float], wall: float = 1.0) -> None:
        self.st = st
        self.autopilot = autopilot
        self.home = home
        self.wall = wall  # wall-clock factor for timeouts (slow machines)
        self.ap = autopilot == "ardupilot"

    # ----------------------------------------------------------------------------- helpers

    def at(self, east: float, north: float) -> tuple[int, int]:
        lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, *self.home)
        return round(float(lat) * 1e7), round(float(lon) * 1e7)

    def command(self, command: int, *params: float, wait_text: float = 0.0) -> Record:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.st.texts.clear()
        self.st.send(self.st.mav.command_long_encode(*self.st.target, command, 0, *p))
        ack = self.st.recv({"COMMAND_ACK"}, 3.0 * self.wall, where=lambda m: m.command == command)
        if wait_text:
            self.st.recv(set(), wait_text)
        rec: Record = {"command": command, "result": None if ack is None else ack.result}
        if wait_text:
            rec["statustext"] = [t for _, t in self.st.texts if "arm" in t.lower()]
        return rec

    def upload(self, items: list[Item], mission_type: int = 0, dup_first: bool = False) -> Record:
        """Upload ``items``; records the vehicle's requests (kind, seq) and its final answer."""
        st = self.st
        st.drain()
        st.send(st.mav.mission_count_encode(*st.target, len(items), mission_type))
        requests: list[list[Any]] = []
        ack = None
        deadline = time.monotonic() + (5.0 + 0.05 * len(items)) * self.wall
        sent_dup = False
        nacks: list[int] = []
        while time.monotonic() < deadline:
            m = st.recv({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}, 1.5 * self.wall,
                        where=lambda m: m.mission_type == mission_type)
            if m is None:
                break
            if m.get_type() == "MISSION_ACK":
                ack = m
                if m.type == 0 or not self.ap:
                    break
                nacks.append(m.type)  # ArduPilot: a NACK does not end the upload, it asks again
                continue
            requests.append([m.get_type(), m.seq])
            if 0 <= m.seq < len(items):
                it = items[m.seq]
                msg = st.mav.mission_item_int_encode(*st.target, m.seq, it.frame, it.command, 0, it.autocontinue,
                                                     *it.params, it.x, it.y, it.z, mission_type)
                st.send(msg)
                if dup_first and m.seq == 0 and not sent_dup:
                    sent_dup = True
                    st.send(msg)
        kinds = sorted({k for k, _ in requests})
        seqs = [s for _, s in requests]
        rec = {"request_kinds": kinds, "request_seqs": seqs if len(seqs) <= 40 else f"{len(seqs)} requests",
               **_ack_record(ack)}
        if nacks:
            rec["nacks"] = nacks
        return rec

    def download(self, mission_type: int = 0, legacy: bool = False) -> Record:
        st = self.st
        # PX4 marks its current item (``current`` 1) only once its navigator has taken a new mission, a few
        # hundred ms after the upload's ACK: wait so that the answer does not depend on the race
        st.drain(0.6)
        st.send(st.mav.mission_request_list_encode(*st.target, mission_type))
        count = st.recv({"MISSION_COUNT"}, 3.0 * self.wall, where=lambda m: m.mission_type == mission_type)
        if count is None:
            return {"count": None}
        items = []
        for seq in range(count.count):
            got = self.request_item(seq, mission_type, legacy)
            items.append(got)
        st.send(st.mav.mission_ack_encode(*st.target, 0, mission_type))
        return {"count": count.count, "has_plan_id": bool(getattr(count, "opaque_id", 0)), "items": items}

    def request_item(self, seq: int, mission_type: int = 0, legacy: bool = False) -> Record:
        st = self.st
        enc = st.mav.mission_request_encode if legacy else st.mav.mission_request_int_encode
        for _ in range(3):
            st.send(enc(*st.target, seq, mission_type))
            m = st.recv({"MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"}, 1.0 * self.wall,
                        where=lambda m: m.mission_type == mission_type)
            if m is not None:
                return _item_record(m) if m.get_type() != "MISSION_ACK" else {"msg": "MISSION_ACK", "ack": m.type}
        return {"msg": None}

    def param_read(self, name: str) -> Record:
        st = self.st
        st.drain()
        st.send(st.mav.param_request_read_encode(*st.target, name.encode(), -1))
        m = st.recv({"PARAM_VALUE"}, 2.0 * self.wall, where=lambda m: m.param_id == name)
        return self._param_record(name, m)

    def param_set(self, name: str, value: float, ptype: int, bytewise: bool) -> Record:
        st = self.st
        st.drain(1.0)  # PX4 also broadcasts a changed parameter later, on every link: not this set's answer
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if bytewise else value
        st.send(st.mav.param_set_encode(*st.target, name.encode(), wire, ptype))
        m = st.recv({"PARAM_VALUE"}, 2.0 * self.wall, where=lambda m: m.param_id == name)
        return self._param_record(name, m)

    @staticmethod
    def _param_record(name: str, m: Message | None) -> Record:
        if m is None:
            return {"param": name, "answer": None}
        raw = struct.unpack("<i", struct.pack("<f", m.param_value))[0]
        return {"param": name, "type": m.param_type, "value": f32(m.param_value), "int_bits": raw}

    def heartbeat(self, wait: float = 1.5) -> Message | None:
        self.st.heartbeat = None
        deadline = time.monotonic() + wait * self.wall
        while self.st.heartbeat is None and time.monotonic() < deadline:
            self.st.recv(set(), 0.05)
        return self.st.heartbeat

    def mode(self, base: int, custom: int, sub: int = 0) -> Record:
        rec = self.command(176, base, custom, sub)
        time.sleep(0.3)
        hb = self.heartbeat(2.5)
        rec["custom_mode"] = None if hb is None else hb.custom_mode
        return rec

    # ----------------------------------------------------------------------------- plans

    def mission(self) -> list[Item]:
        """A mission with every command the product sends, with parameters a vehicle may drop or change."""
        hx, hy = self.at(0, 0)
        ax, ay = self.at(30, 0)
        bx, by = self.at(30, 30)
        cx, cy = self.at(0, 30)
        items = [Item(6, 22, (15.7, 0, 0, 0), hx, hy, 10.0),
                 Item(6, 16, (2.7, 3.0, 1.0, 45.0), ax, ay, 12.345),
                 Item(2, 178, (1, 4.5, -1, 0)),
                 Item(2, 178, (2.6, 3.0, 40, 7.0)),
                 Item(6, 16, (0, 0, 0, float("nan")), bx, by, 10.0),
                 Item(6, 19, (3, 0, 0, 0), bx, by, 10.0),
                 Item(6, 21, (0, 0, 0, 0), cx, cy, 0.0),
                 Item(6, 21, (0, 0, 0, 90.0), cx, cy, 0.0),
                 Item(6, 21, (0, 0, 0, -45.0), cx, cy, 0.0),
                 Item(6, 21, (12.5, 1.0, 0, 0), cx, cy, 0.0),
                 Item(6, 19, (2.4, 0, -5.0, 0), bx, by, 10.0),
                 Item(6, 19, (1.0, 0, 5.0, 1.0), bx, by, 10.0),
                 Item(2, 20)]
        if self.ap:
            items.insert(0, Item(0, 16, (0, 0, 0, 0), hx, hy, self.home[2]))
        return items

    def fence(self) -> list[Item]:
        corners = [self.at(-50, -50), self.at(80, -50), self.at(80, 80), self.at(-50, 80)]
        items = [Item(5, 5001, (4, 0, 0, 0), x, y, 0.0) for x, y in corners]
        ex, ey = self.at(15, 15)
        items.append(Item(5, 5004, (5.0, 0, 0, 0), ex, ey, 0.0))
        return items

    def polygon(self, n: int) -> list[Item]:
        pts = [self.at(60 * math.cos(2 * math.pi * k / n), 60 * math.sin(2 * math.pi * k / n)) for k in range(n)]
        return [Item(5, 5001, (n, 0, 0, 0), x, y, 0.0) for x, y in pts]

    def rally(self) -> list[Item]:
        return [Item(6, 5100, (0, 0, 0, 0), *self.at(-20, 0), 15.0),
                Item(6, 5100, (0, 0, 0, 0), *self.at(0, -20), 15.0)]

    def flight_plan(self) -> list[Item]:
        hx, hy = self.at(0, 0)
        ax, ay = self.at(25, 0)
        items = [Item(6, 22, (0, 0, 0, 0), hx, hy, 8.0), Item(6, 16, (0, 0, 0, 0), ax, ay, 8.0),
                 Item(6, 21, (0, 0, 0, 0), ax, ay, 0.0)]
        if self.ap:
            items.insert(0, Item(0, 16, (0, 0, 0, 0), hx, hy, self.home[2]))
        return items

    # ----------------------------------------------------------------------------- the steps

    def boot_steps(self) -> Iterator[tuple[str, Callable[[], Any]]]:
        yield "heartbeat", self._heartbeat_record
        yield "arm_before_ready", lambda: self.command(400, 1, wait_text=1.0)

    def _heartbeat_record(self) -> Record:
        hb = self.heartbeat(5.0)
        if hb is None:
            return {"heartbeat": None}
        return {"type": hb.type, "autopilot": hb.autopilot, "custom_mode_enabled": bool(hb.base_mode & 1),
                "armed": bool(hb.base_mode & 128)}

    def wait_ready(self, timeout: float) -> float:
        """Wall seconds until the vehicle reports a home position (it has a position estimate)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            self.st.drain()
            self.st.send(self.st.mav.command_long_encode(*self.st.target, 512, 0, 242, 0, 0, 0, 0, 0, 0))
            m = self.st.recv({"HOME_POSITION"}, 2.0)
            if m is not None and m.latitude != 0:
                return time.monotonic() - t0
        raise TimeoutError(f"no home position after {timeout:.0f} s")

    def protocol_steps(self) -> Iterator[tuple[str, Callable[[], Any]]]:
        ap = self.ap
        mission, fence, rally = self.mission(), self.fence(), self.rally()
        yield "clear_all_initial", lambda: _ack_record(self._clear(255))
        yield "empty_download", lambda: self.download(0)
        yield "upload_mission", lambda: self.upload(mission)
        yield "download_mission", lambda: self.download(0)
        yield "download_mission_legacy", lambda: self.download(0, legacy=True)
        yield "request_item_2_twice", lambda: [self.request_item(2), self.request_item(2)]
        yield "request_past_end", lambda: self.request_item(len(mission) + 3)
        yield "upload_mission_duplicate_item", lambda: self.upload(mission, dup_first=True)
        if ap:  # the fence storage: one polygon of n vertices (the README: 69 taken, 70 refused after the transfer)
            for n in (69, 70):
                yield f"fence_polygon_{n}", functools.partial(self.upload, self.polygon(n), 1)
        yield "upload_fence", lambda: self.upload(fence, 1)
        yield "download_fence", lambda: self.download(1)
        yield "upload_rally", lambda: self.upload(rally, 2)
        yield "download_rally", lambda: self.download(2)
        yield "set_current_2", lambda: self._set_current(2)
        yield "set_current_cmd_3", lambda: self._set_current_cmd(3)
        yield "set_current_out_of_range", lambda: self._set_current_cmd(len(mission) + 5)
        if ap:
            yield "spline_waypoint", lambda: self.upload([*mission[:2], Item(6, 82, (1, 0, 0, 0), *self.at(5, 5), 9.0)])
        else:
            yield "spline_waypoint", lambda: self.upload([mission[0], Item(6, 82, (1, 0, 0, 0), *self.at(5, 5), 9.0)])
        yield "after_refusal_download_count", lambda: self.download(0)["count"]
        limits = {"ardupilot": [(0, 651), (0, 650), (1, 103), (2, 30)],
                  "px4": [(1, 65), (1, 64), (2, 9), (2, 8), (0, 65535)]}[self.autopilot]
        for mtype, n in limits:
            yield f"capacity_type{mtype}_count{n}", functools.partial(self._capacity, mtype, n)
        for mtype, hi in ((0, 1000) if ap else (0, 65535), (1, 300), (2, 300)):
            yield f"largest_count_type{mtype}", functools.partial(self._largest_count, mtype, hi)
        yield "after_capacity_download_count", lambda: self.download(0)["count"]
        yield "clear_mission", lambda: _ack_record(self._clear(0))
        yield "after_clear_mission", lambda: [self.download(0)["count"], self.download(1)["count"],
                                              self.download(2)["count"]]
        yield "clear_fence", lambda: _ack_record(self._clear(1))
        yield "clear_rally", lambda: _ack_record(self._clear(2))
        yield "after_clear_each", lambda: [self.download(t)["count"] for t in (0, 1, 2)]

    def param_steps(self) -> Iterator[tuple[str, Callable[[], Any]]]:
        if self.ap:
            yield "read", lambda: [self.param_read(n) for n in ("WPNAV_SPEED", "FENCE_ENABLE", "FENCE_TYPE",
                                                                 "FENCE_ALT_MAX", "FENCE_ACTION")]
            yield "set_real32", lambda: self.param_set("FENCE_ALT_MAX", 80.5, 9, bytewise=False)
            yield "set_int8", lambda: self.param_set("FENCE_ENABLE", 1, 2, bytewise=False)
            yield "set_int8_wrong_type", lambda: self.param_set("FENCE_ACTION", 2, 9, bytewise=False)
            yield "reread", lambda: [self.param_read(n) for n in ("FENCE_ALT_MAX", "FENCE_ENABLE", "FENCE_ACTION")]
            yield "set_back", lambda: self.param_set("FENCE_ENABLE", 0, 2, bytewise=False)
        else:
            yield "read", lambda: [self.param_read(n) for n in ("MIS_TAKEOFF_ALT", "GF_ACTION", "GF_MAX_VER_DIST",
                                                                 "GF_MAX_HOR_DIST", "COM_OF_LOSS_T")]
            yield "set_real32", lambda: self.param_set("GF_MAX_VER_DIST", 80.5, 9, bytewise=False)
            yield "set_int32_bytewise", lambda: self.param_set("GF_ACTION", 1, 6, bytewise=True)
            yield "set_int32_wrong_type", lambda: self.param_set("GF_ACTION", 3, 9, bytewise=False)
            yield "reread", lambda: [self.param_read(n) for n in ("GF_MAX_VER_DIST", "GF_ACTION")]
        yield "unknown", lambda: self.param_read("NO_SUCH_PARAM")

    def mode_steps(self) -> Iterator[tuple[str, Callable[[], Any]]]:
        if self.ap:
            for name, number in (("LOITER", 5), ("GUIDED", 4), ("AUTO", 3), ("RTL", 6), ("LAND", 9),
                                 ("STABILIZE", 0), ("BRAKE", 17), ("NO_SUCH", 99)):
                yield name, functools.partial(self.mode, 1, number)
            yield "arm_in_RTL", lambda: [self.mode(1, 6), self.command(400, 1, wait_text=1.0)]
            yield "back_to_GUIDED", lambda: self.mode(1, 4)
        else:
            for name, main, sub in (("HOLD", 4, 3), ("MISSION", 4, 4), ("RTL", 4, 5), ("LAND", 4, 6),
                                    ("TAKEOFF", 4, 2), ("POSCTL", 3, 0), ("ALTCTL", 2, 0), ("OFFBOARD", 6, 0),
                                    ("NO_SUCH", 13, 0)):
                yield name, functools.partial(self.mode, 1, main, sub)
            yield "arm_in_LAND", lambda: [self.mode(1, 4, 6), self.command(400, 1, wait_text=1.0)]
            yield "back_to_HOLD", lambda: self.mode(1, 4, 3)

    def _clear(self, mission_type: int) -> Message | None:
        self.st.drain()
        self.st.send(self.st.mav.mission_clear_all_encode(*self.st.target, mission_type))
        return self.st.recv({"MISSION_ACK"}, 3.0 * self.wall)

    def _set_current(self, seq: int) -> Record:
        self.st.drain()
        self.st.send(self.st.mav.mission_set_current_encode(*self.st.target, seq))
        m = self.st.recv({"MISSION_CURRENT"}, 3.0 * self.wall, where=lambda m: m.seq == seq)
        return {"mission_current": None if m is None else m.seq}

    def _set_current_cmd(self, seq: int) -> Record:
        rec = self.command(224, seq)
        m = self.st.recv({"MISSION_CURRENT"}, 2.0 * self.wall)
        rec["mission_current"] = None if m is None else m.seq
        return rec

    def _capacity(self, mission_type: int, count: int) -> Record:
        st = self.st
        st.drain()
        st.send(st.mav.mission_count_encode(*st.target, count, mission_type))
        m = st.recv({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}, 3.0 * self.wall,
                    where=lambda m: m.mission_type == mission_type)
        if m is None:
            rec: Record = {"answer": None}
        elif m.get_type() == "MISSION_ACK":
            rec = {"answer": "MISSION_ACK", "ack": m.type}
        else:
            rec = {"answer": "request", "seq": m.seq}
            # give up on the transfer: an upload of 0 items ends it on both stacks
            st.send(st.mav.mission_count_encode(*st.target, 0, mission_type))
            st.recv({"MISSION_ACK"}, 3.0 * self.wall)
        return rec

    def _largest_count(self, mission_type: int, hi: int) -> int:
        """The largest MISSION_COUNT the vehicle starts a transfer for (binary search up to ``hi``)."""
        lo = 0
        if self._capacity(mission_type, hi).get("answer") == "request":
            return hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if self._capacity(mission_type, mid).get("answer") == "request":
                lo = mid
            else:
                hi = mid
        return lo

    # ----------------------------------------------------------------------------- the flight

    def fly(self, timeout_sim: float = 150.0) -> Record:
        """Arm, start the mission, follow it to the automatic disarm; the progress as the vehicle reported it."""
        st = self.st
        rec: Record = {"upload": self.upload(self.flight_plan())}
        if self.ap:  # GLOBAL_POSITION_INT only when asked
            self.command(511, 33, 100_000)
            self.command(511, 42, 200_000)
        rec["mode"] = self.mode(1, 4) if self.ap else self.mode(1, 4, 3)
        st.keep_seen = True  # the track from before the arming; the progress records from the start on
        st.seen.clear()
        arm = self.command(400, 1)
        rec["arm"] = arm["result"]
        if self.ap:
            rec["auto"] = self.mode(1, 3)
        else:
            rec["auto"] = self.mode(1, 4, 4)
        rec["start"] = self.command(300, 0, 0)["result"]
        before = [m for m in st.seen if m.get_type() == "GLOBAL_POSITION_INT"]
        st.seen.clear()
        current: list[int] = []
        reached: list[int] = []
        modes: list[int] = []
        track: list[list[float]] = []
        armed_seen = True
        t_start = None
        t_end = None
        deadline = time.monotonic() + timeout_sim / max(st.speedup, 1.0) * 1.5 * self.wall + 20.0
        while time.monotonic() < deadline:
            st.recv(set(), 0.1)
            for m in [*before, *st.seen]:
                kind = m.get_type()
                if kind == "MISSION_CURRENT" and (not current or current[-1] != m.seq):
                    current.append(m.seq)
                elif kind == "MISSION_ITEM_REACHED" and (not reached or reached[-1] != m.seq):
                    reached.append(m.seq)
                elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    if not modes or modes[-1] != m.custom_mode:
                        modes.append(m.custom_mode)
                    armed_seen = bool(m.base_mode & 128)
                elif kind == "GLOBAL_POSITION_INT":
                    t = m.time_boot_ms / 1000.0
                    if not track or t - track[-1][0] >= 0.5:
                        e, n, _ = pymap3d.geodetic2enu(m.lat / 1e7, m.lon / 1e7, self.home[2], *self.home)
                        track.append([round(t, 2), round(float(e), 2), round(float(n), 2), m.relative_alt / 1000.0])
                    if t_start is None and m.relative_alt > 500:
                        t_start = t
                    if t_start is not None and m.relative_alt < 300 and t_end is None:
                        t_end = t
            st.seen.clear()
            before = []
            if not armed_seen:
                break
        st.keep_seen = False
        rec.update({"mission_current": current, "mission_item_reached": reached, "modes": modes,
                    "disarmed": not armed_seen})
        return rec | {"_track": track}


SECTIONS = ("protocol", "params", "modes")


def run(script: Script, ready_timeout: float, log: Callable[[str], None] = lambda _: None) -> Record:
    """Every section of the script in order; a step that raises is recorded as its error."""
    out: Record = {}

    def section(name: str, steps: Iterator[tuple[str, Callable[[], Any]]]) -> None:
        rec: Record = {}
        for step, fn in steps:
            try:
                rec[step] = fn()
            except Exception as exc:
                rec[step] = {"error": repr(exc)}
            log(f"{name}.{step}: {rec[step]}")
        out[name] = rec

    section("boot", script.boot_steps())
    out["_ready_after_s"] = round(script.wait_ready(ready_timeout), 1)
    section("protocol", script.protocol_steps())
    section("params", script.param_steps())
    section("modes", script.mode_steps())
    flight = script.fly()
    out["_track"] = flight.pop("_track")
    out["flight"] = flight
    log(f"flight: {flight}")
    return out
