"""A mock fleet spread over worker processes, for fleets too large for one interpreter.

Every mock vehicle is a thread that steps its physics a few hundred times a wall second; two dozen of
them in the GCS's own process starve its setpoint streams of the GIL, and the watchdogs hold the
vehicles. ``ProcessMockFleet`` runs the same ``MockVehicle`` objects in ``processes`` child
processes (each vehicle still on its own UDP port and system id) and brings their flown logs back
when asked, so a test can judge a flight of the whole fleet from what the vehicles flew.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from sitl_mocks.faults import Faults
from sitl_mocks.vehicle import FlightParams, MockVehicle, Personality, TelemetrySample
from sitl_mocks.wire import UdpPort

START_TIMEOUT_S = 60.0
REPLY_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class VehicleSpec:
    """One mock vehicle of a process fleet (what ``MockVehicle`` takes, minus the transport)."""

    system_id: int
    autopilot: Personality = "px4"
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    speedup: float = 1.0
    faults: Faults = field(default_factory=Faults)
    flight: FlightParams | None = None


@dataclass(frozen=True)
class VehicleState:
    """A cheap snapshot of one vehicle: simulated time, local ENU position at home, armed, mode."""

    t: float
    position: tuple[float, float, float]
    armed: bool
    mode: str
    samples: int


@dataclass
class FlownLog:
    """Everything one vehicle logged: its physics steps and the time stamps of the setpoints it received."""

    telemetry: list[TelemetrySample]
    setpoints: list[tuple[float, float]]
    events: list[tuple[float, str]]


def _serve(specs: Sequence[VehicleSpec], conn: Connection) -> None:
    """Child process: start the vehicles, report their GCS URLs, then answer commands until 'stop'."""
    vehicles: list[MockVehicle] = []
    urls: list[str] = []
    for s in specs:
        port = UdpPort(listen=0)
        urls.append(f"udpout://127.0.0.1:{port.local_port}")
        vehicles.append(MockVehicle(port, s.system_id, s.autopilot, home=s.home, speedup=s.speedup,
                                    faults=s.faults, flight=s.flight).start())
    conn.send(urls)
    try:
        while True:
            command = conn.recv()
            if command == "stop":
                break
            reply: list[Any] = []
            for v in vehicles:
                with v._lock:
                    if command == "state":
                        x, y, z = (float(c) for c in v.position)
                        reply.append(VehicleState(v.sim_time, (x, y, z), bool(v.armed), v.mode, len(v.log)))
                    else:  # "logs"
                        reply.append(FlownLog(list(v.log), list(v.setpoint_log), list(v.events)))
            conn.send(reply)
    finally:
        for v in vehicles:
            v.stop()
        conn.send("stopped")


class ProcessMockFleet:
    """Mock vehicles of ``specs`` spread round-robin over ``processes`` child processes.

    Same surface as ``MockFleet`` where tests need it: ``urls`` and ``system_ids`` in spec order, plus
    ``states()`` (cheap, for polling a flight) and ``logs()`` (every vehicle's flown log).
    """

    def __init__(self, specs: Sequence[VehicleSpec], processes: int = 2) -> None:
        if not specs:
            raise ValueError("a fleet needs at least one vehicle")
        if len({s.system_id for s in specs}) != len(specs):
            raise ValueError("system ids must be distinct")
        self.specs = list(specs)
        self.processes = max(1, min(processes, len(specs)))
        self.urls: list[str] = []  # once started
        self.system_ids = [spec.system_id for spec in self.specs]
        self.autopilots: list[Personality] = [spec.autopilot for spec in self.specs]
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        self._slices = [list(range(k, len(specs), self.processes)) for k in range(self.processes)]

    def start(self) -> ProcessMockFleet:
        ctx = mp.get_context("spawn")
        urls: dict[int, str] = {}
        for part in self._slices:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=([self.specs[i] for i in part], child), daemon=True,
                               name="mock-fleet")
            proc.start()
            self._conns.append(parent)
            self._procs.append(proc)
        for part, conn in zip(self._slices, self._conns, strict=True):
            if not conn.poll(START_TIMEOUT_S):
                self.stop()
                raise RuntimeError("a mock fleet process did not start")
            urls.update(zip(part, conn.recv(), strict=True))
        self.urls = [urls[i] for i in range(len(self.specs))]
        return self

    def _ask(self, command: str) -> list[Any]:
        for conn in self._conns:
            conn.send(command)
        answers: dict[int, Any] = {}
        for part, conn in zip(self._slices, self._conns, strict=True):
            if not conn.poll(REPLY_TIMEOUT_S):
                raise RuntimeError(f"a mock fleet process did not answer {command!r}")
            answers.update(zip(part, conn.recv(), strict=True))
        return [answers[i] for i in range(len(self.specs))]

    def states(self) -> list[VehicleState]:
        return self._ask("state")

    def logs(self) -> list[FlownLog]:
        return self._ask("logs")


    def stop(self) -> None:
        for conn, proc in zip(self._conns, self._procs, strict=True):
            try:
                conn.send("stop")
                if conn.poll(10.0):
                    conn.recv()
            except (OSError, EOFError):
                pass
            proc.join(timeout=10.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
        self._conns, self._procs = [], []

    def __enter__(self) -> ProcessMockFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
