"""Two link quirks checked on a real SITL and on the mock: ``python -m tests.sitl_mocks.quirks ardupilot|px4 [--mock]``.

- ``abandoned_upload``: a mission of 6 waypoints, then an upload of 6 others abandoned after 3 items
  (the station stops answering): what the vehicle answers, and what it holds afterwards (ArduPilot
  writes items as they arrive; PX4 keeps the old plan).
- ``second_peer``: a second ground station on another UDP port sends a HEARTBEAT and PARAM_REQUEST_READ:
  does the vehicle answer it (the mock's UDP vehicles answer whoever wrote last; PX4's mavlink instance is
  said to keep its first partner)?

Real SITL: the same starters as ``tests.sitl_mocks.record`` (instance 20, ports 14810 / 14550, PX4 in a
private network namespace). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.sitl_mocks.conformance import Item, Script, Station
from tests.sitl_mocks.record import HOME, SPEEDUP, ardupilot, in_private_network, px4


def waypoints(script: Script, north: float) -> list[Item]:
    items = [Item(6, 16, (0, 0, 0, 0), *script.at(10.0 * k, north), 20.0 + k) for k in range(6)]
    if script.ap:
        items.insert(0, Item(0, 16, (0, 0, 0, 0), *script.at(0, 0), HOME[2]))
    return items


def abandoned_upload(script: Script) -> dict[str, Any]:
    st = script.st
    old, new = waypoints(script, 0.0), waypoints(script, 50.0)
    assert script.upload(old)["ack"] == 0
    st.drain()
    st.send(st.mav.mission_count_encode(*st.target, len(new), 0))
    answered, acks = [], []
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        m = st.recv({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}, 3.0)
        if m is None:
            break
        if m.get_type() == "MISSION_ACK":
            acks.append(m.type)
            break
        if m.seq < 3 + int(script.ap):
            it = new[m.seq]
            st.send(st.mav.mission_item_int_encode(*st.target, m.seq, it.frame, it.command, 0, it.autocontinue,
                                                   *it.params, it.x, it.y, it.z, 0))
            answered.append(m.seq)
    st.drain(1.0)
    held = script.download().get("items") or []
    where = {(n.x, n.y): "new" for n in new[int(script.ap):]} | {(o.x, o.y): "old" for o in old[int(script.ap):]}
    return {"answered": sorted(set(answered)), "acks": acks,
            "held": [where.get((it.get("x"), it.get("y")), "home") for it in held]}


def second_peer(script: Script, first: Station) -> dict[str, Any]:
    other = Station(listen_port=0, peer=first.peer, speedup=first.speedup)
    try:
        other.target = first.target
        for _ in range(5):
            other.send(other.mav.heartbeat_encode(6, 8, 0, 0, 4))
            other.send(other.mav.param_request_read_encode(*first.target, b"SYSID_THISMAV" if script.ap
                                                           else b"MAV_SYS_ID", -1))
            time.sleep(0.3)
        got = other.recv({"PARAM_VALUE", "HEARTBEAT"}, 3.0)
        first.drain()
        still = first.recv({"HEARTBEAT"}, 3.0)
        return {"second_station_answered": got is not None and got.get_type(),
                "first_station_still_served": still is not None}
    finally:
        other.close()


def probe(autopilot: str, mock: bool, keep_first_peer: bool = True) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix=f"quirks-{autopilot}-"))
    try:
        if mock:
            from sitl_mocks.vehicle import MockVehicle
            from sitl_mocks.wire import UdpPort

            st = Station(listen_port=0, speedup=SPEEDUP)
            port = UdpPort(listen=0, target=("127.0.0.1", st.sock.getsockname()[1]), keep_first=keep_first_peer)
            vehicle = MockVehicle(port, 1,
                                  autopilot, home=HOME, speedup=SPEEDUP).start()  # type: ignore[arg-type]
            st.peer = ("127.0.0.1", port.local_port)
            version = "mock"
            ctx = None
        else:
            ctx = (ardupilot if autopilot == "ardupilot" else px4)(work, SPEEDUP)
            st, version = ctx.__enter__()
        try:
            deadline = time.monotonic() + 60
            while st.heartbeat is None and time.monotonic() < deadline:
                st.recv(set(), 0.1)
            script = Script(st, autopilot, HOME)
            script.wait_ready(240.0)
            out = {"autopilot": autopilot, "version": version, "abandoned_upload": abandoned_upload(script)}
            out["second_peer"] = second_peer(script, st)
            return out
        finally:
            if ctx is not None:
                ctx.__exit__(None, None, None)
            else:
                vehicle.stop()
                st.close()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("autopilot", choices=["ardupilot", "px4"])
    ap.add_argument("--mock", action="store_true", help="the mock personality instead of the real SITL")
    ap.add_argument("--answer-anyone", action="store_true", help="the mock without keep_first (its default)")
    args = ap.parse_args(argv)
    if not args.mock and (code := in_private_network("tests.sitl_mocks.quirks", argv)) is not None:
        return code
    print(json.dumps(probe(args.autopilot, args.mock, not args.answer_anyone)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
