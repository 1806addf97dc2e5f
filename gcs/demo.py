"""``make run``: the service on SQLite, a mock fleet of the demo preset's size, the demo mission planned
and uploaded through the REST API, the viewer URL printed; then it keeps serving until Ctrl-C.

``--once`` exits after the upload (0 when every vehicle verified), for tests and CI.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

import httpx

from gcs.jsontypes import JsonObject
from gcs.settings import ServiceSettings

if TYPE_CHECKING:
    from planner.model import Mission


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class _Server:
    """uvicorn in a thread, so the demo can drive the API over real HTTP from this process."""

    def __init__(self, settings: ServiceSettings) -> None:
        import uvicorn

        from gcs.api.app import create_app

        config = uvicorn.Config(create_app(settings), host=settings.host, port=settings.port,
                                log_level="warning", access_log=False)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="uvicorn", daemon=True)

    def start(self, timeout: float = 60.0) -> None:
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the service did not start (see the log above)")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(20)


def _follow(http: httpx.Client, mission_id: str) -> JsonObject:
    """Print the plan's progress from the server-sent events until it ends."""
    last: JsonObject = {}
    shown = ""
    with http.stream("GET", f"/v1/missions/{mission_id}/events", timeout=None) as stream:
        for line in stream.iter_lines():
            if not line.startswith("data:"):
                continue
            last = json.loads(line[5:])
            p = last.get("progress") or {}
            text = f"  {last['status']}" + (
                f" stage {last['stage']} {p.get('done', 0)}/{p.get('total', 0)}" if last.get("stage") else ""
            )
            if text != shown:
                print(text, flush=True)
                shown = text
    return last


def _upload(http: httpx.Client, mission_id: str, vehicles: dict[str, JsonObject]) -> JsonObject:
    r = http.post(f"/v1/missions/{mission_id}/uploads", json={"vehicles": vehicles})
    r.raise_for_status()
    url = r.json()["status_url"]
    while True:
        status: JsonObject = http.get(url).json()
        if status["status"] in ("done", "failed"):
            return status
        time.sleep(0.2)


def _mock_fleet(stack: ExitStack, mission: Mission) -> dict[str, JsonObject]:
    """One mock vehicle per UAV, each with its UAV's autopilot personality and its own system id: the
    upload request's vehicle entries (JSON, as a client sends them)."""
    from sitl_mocks.fleet import MockFleet

    vehicles: dict[str, JsonObject] = {}
    sysid = 1
    for autopilot in ("px4", "ardupilot"):
        uavs = [u for u in mission.fleet if u.autopilot == autopilot]
        if not uavs:
            continue
        home = (mission.origin.lat, mission.origin.lon, mission.origin.alt)
        fleet = stack.enter_context(MockFleet(len(uavs), autopilot, speedup=20.0, home=home, first_system_id=sysid))
        for u, url, sid in zip(uavs, fleet.urls, fleet.system_ids, strict=True):
            vehicles[u.id] = {"url": url, "system_id": sid, "autopilot": autopilot}
        sysid += len(uavs)
    return vehicles


def _plan_and_upload(http: httpx.Client, mission: Mission, seed: int,
                     vehicles: dict[str, JsonObject]) -> tuple[str, bool] | None:
    """POST the mission, follow it to its plan, upload it: (mission id, every vehicle verified); None when
    the mission was refused or not planned."""
    body = mission.model_dump(mode="json", by_alias=True)
    r = http.post("/v1/missions", json=body, headers={"Idempotency-Key": f"demo-seed-{seed}"})
    if r.status_code != 202:
        print(f"mission refused: {r.status_code} {r.text}", file=sys.stderr)
        return None
    mid: str = r.json()["id"]
    print(f"mission {mid} accepted; planning:")
    end = _follow(http, mid)
    if end.get("status") != "done":
        print(f"planning ended {end.get('status')}: {end.get('reason')}", file=sys.stderr)
        return None
    plan = http.get(f"/v1/missions/{mid}/plan").json()
    obj = plan["objective"]
    print(f"plan: F = {obj['F']:.1f} s, makespan {obj['makespan']:.1f} s, "
          f"{sum(len(u['tasks']) for u in plan['uavs'])} tasks on {len(plan['uavs'])} UAVs")
    status = _upload(http, mid, vehicles)
    print(f"upload {status['status']}:")
    for uav, v in status["vehicles"].items():
        err = f"  ({v['error']})" if v.get("error") else ""
        print(f"  {uav:8s} {v['state']:9s} {v['items_verified']}/{v['items_total']} items verified{err}")
    return mid, status["status"] == "done"


def run(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs.demo", description=__doc__)
    parser.add_argument("--port", type=int, default=8000, help="service port (a free one if 8000 is taken)")
    parser.add_argument("--data-dir", type=Path, default=Path("var/demo"), help="SQLite file and path DB here")
    parser.add_argument("--seed", type=int, default=1, help="seed of the demo mission")
    parser.add_argument("--once", action="store_true", help="exit after the upload verified (or failed)")
    args = parser.parse_args(argv)

    from planner.scenarios import generate

    port = args.port if args.port and _port_free(args.port) else _free_port()
    args.data_dir.mkdir(parents=True, exist_ok=True)
    settings = ServiceSettings(
        host="127.0.0.1", port=port, database_url=f"sqlite:///{(args.data_dir / 'gcs.sqlite3').resolve()}",
        planning={"path_db_dir": args.data_dir / "pathdb"},
    )
    mission = generate("demo", args.seed)
    with ExitStack() as stack:
        vehicles = _mock_fleet(stack, mission)
        listing = ", ".join(f"{k}={v['url']}" for k, v in vehicles.items())
        print(f"mock fleet: {len(vehicles)} vehicles ({listing})")
        server = _Server(settings)
        server.start()
        stack.callback(server.stop)
        base = settings.base_url(port)
        print(f"service: {base}  (API docs {base}/docs, metrics {base}/metrics)")
        with httpx.Client(base_url=base, timeout=30) as http:
            done = _plan_and_upload(http, mission, args.seed, vehicles)
        if done is None:
            return 1
        mid, ok = done
        print(f"viewer: {base}/missions/{mid}/view", flush=True)
        if args.once:
            return 0 if ok else 1
        print("serving until Ctrl-C", flush=True)
        try:
            while server.thread.is_alive():
                time.sleep(0.5)
        except KeyboardInterrupt:
            print("stopping")
        return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(run())
