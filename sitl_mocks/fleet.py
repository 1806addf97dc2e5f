"""A fleet of mock vehicles, each on its own UDP (or TCP) port with its own system id.

``with MockFleet(3, "px4", speedup=10) as fleet:`` starts them in threads; ``fleet.urls`` are the
ground-station-side connection URLs (MAVSDK's forms), ``fleet.system_ids`` their system ids, and every
vehicle's flown telemetry log stays available after the flight for tests that check visits,
separation and timing. Building the GCS's links from the URLs is the GCS's business, not the mock's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Literal

from sitl_mocks.faults import Faults
from sitl_mocks.vehicle import FlightParams, MockVehicle, Personality, TelemetrySample
from sitl_mocks.wire import Port, TcpServerPort, UdpPort


class MockFleet:
    """``count`` mock vehicles, system ids ``first_system_id`` onwards.

    ``base_port`` 0 picks free ports. With ``gcs_listens`` the vehicles send to 127.0.0.1:base_port+i
    like PX4 SITL (the GCS uses udpin://); otherwise each vehicle listens and the GCS uses udpout:// /
    tcpout://. ``keep_first_peer``: each UDP vehicle serves only its first ground station, as the real SITLs
    do (``UdpPort``); off by default because the GCS's tests reconnect from new ports.
    """

    def __init__(
        self,
        count: int,
        autopilot: Personality = "px4",
        base_port: int = 0,
        speedup: float = 1.0,
        faults: Faults | Sequence[Faults] | None = None,
        home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        gcs_listens: bool = False,
        link: Literal["udp", "tcp"] = "udp",
        first_system_id: int = 1,
        flight: FlightParams | None = None,
        item_timeout: float = 0.25,
        item_retries: int = 5,
        signing_keys: Sequence[bytes | None] | None = None,
        ready_time: float = 0.0,
        keep_first_peer: bool = False,
    ) -> None:
        if count < 1:
            raise ValueError("count must be >= 1")
        if gcs_listens and base_port == 0:
            raise ValueError("gcs_listens needs a base_port (the GCS listens on base_port + i)")
        per = _faults_per_vehicle(faults, count)
        self.autopilot = autopilot
        self.vehicles: list[MockVehicle] = []
        self.urls: list[str] = []
        self.system_ids = [first_system_id + i for i in range(count)]
        keys = list(signing_keys) if signing_keys is not None else [None] * count
        for i in range(count):
            port, url = _vehicle_port(base_port + i if base_port else 0, gcs_listens, link, keep_first_peer)
            self.urls.append(url)
            self.vehicles.append(MockVehicle(
                port, self.system_ids[i], autopilot, home=home, speedup=speedup, faults=per[i],
                flight=flight, item_timeout=item_timeout, item_retries=item_retries, signing_key=keys[i],
                ready_time=ready_time))

    def start(self) -> MockFleet:
        for v in self.vehicles:
            v.start()
        return self

    def stop(self) -> None:
        for v in self.vehicles:
            v.stop()

    def __enter__(self) -> MockFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def telemetry(self, index: int) -> list[TelemetrySample]:
        """The flown log of vehicle ``index`` (a copy)."""
        v = self.vehicles[index]
        with v._lock:
            return list(v.log)


def _faults_per_vehicle(faults: Faults | Sequence[Faults] | None, count: int) -> list[Faults]:
    """One ``Faults`` per vehicle: a single one repeated with its seed offset by the index, or one each."""
    if isinstance(faults, Faults) or faults is None:
        return [replace(faults, seed=faults.seed + i) if faults else Faults() for i in range(count)]
    per = list(faults)
    if len(per) != count:
        raise ValueError(f"faults has {len(per)} entries for {count} vehicles")
    return per


def _vehicle_port(number: int, gcs_listens: bool, link: Literal["udp", "tcp"], keep_first: bool) -> tuple[Port, str]:
    """The vehicle's transport on port ``number`` (0: a free one) and the URL the GCS connects with."""
    if gcs_listens:
        target = ("127.0.0.1", number)
        return UdpPort(listen=0, target=target, keep_first=keep_first), f"udpin://127.0.0.1:{number}"
    if link == "tcp":
        server = TcpServerPort(number)
        return server, f"tcpout://127.0.0.1:{server.local_port}"
    udp = UdpPort(listen=number, keep_first=keep_first)
    return udp, f"udpout://127.0.0.1:{udp.local_port}"
