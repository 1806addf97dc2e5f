"""A fleet of mock vehicles, each on its own UDP (or TCP) port with its own system id.

``with MockFleet(3, "px4", speedup=10) as fleet:`` starts them in threads; ``fleet.urls`` are the
GCS-side connection URLs, ``fleet.links()`` ready ``VehicleLink`` values, and every vehicle's flown
telemetry log stays available after the flight for tests that check visits, separation and timing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Literal

from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.transport import MavutilTransport
from gcs.mavlink.upload import VehicleLink
from sitl_mocks.faults import Faults
from sitl_mocks.vehicle import FlightParams, MockVehicle, Personality, TelemetrySample


class MockFleet:
    """``count`` mock vehicles, system ids ``first_system_id`` onwards.

    ``base_port`` 0 picks free ports. With ``gcs_listens`` the vehicles send to 127.0.0.1:base_port+i
    like PX4 SITL (the GCS uses udpin://); otherwise each vehicle listens and the GCS uses udpout:// /
    tcpout://.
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
    ) -> None:
        if count < 1:
            raise ValueError("count must be >= 1")
        if gcs_listens and base_port == 0:
            raise ValueError("gcs_listens needs a base_port (the GCS listens on base_port + i)")
        if isinstance(faults, Faults) or faults is None:
            per = [replace(faults, seed=faults.seed + i) if faults else Faults() for i in range(count)]
        else:
            per = list(faults)
            if len(per) != count:
                raise ValueError(f"faults has {len(per)} entries for {count} vehicles")
        self.autopilot = autopilot
        self.vehicles: list[MockVehicle] = []
        self.urls: list[str] = []
        self.system_ids = [first_system_id + i for i in range(count)]
        keys = list(signing_keys) if signing_keys is not None else [None] * count
        for i in range(count):
            port = base_port + i if base_port else 0
            if gcs_listens:
                own, gcs = f"udpout://127.0.0.1:{port}", f"udpin://127.0.0.1:{port}"
            elif link == "tcp":
                own, gcs = f"tcpin://127.0.0.1:{port}", ""
            else:
                own, gcs = f"udpin://127.0.0.1:{port}", ""
            transport = MavutilTransport(own, source_system=self.system_ids[i], source_component=1,
                                         signing_key=keys[i])
            if not gcs:
                scheme = "tcpout" if link == "tcp" else "udpout"
                gcs = f"{scheme}://127.0.0.1:{transport.local_port}"
            self.urls.append(gcs)
            self.vehicles.append(MockVehicle(
                transport, self.system_ids[i], autopilot, home=home, speedup=speedup, faults=per[i],
                flight=flight, item_timeout=item_timeout, item_retries=item_retries))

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

    def links(self, uavs: Sequence[str] | None = None, timing: LinkTiming | None = None,
              backend: Literal["pymavlink", "mavsdk"] = "pymavlink",
              signing_keys: Sequence[bytes | None] | None = None) -> dict[str, VehicleLink]:
        """UAV id -> VehicleLink for every vehicle (ids default to uav1, uav2, ...)."""
        names = list(uavs) if uavs is not None else [f"uav{i + 1}" for i in range(len(self.vehicles))]
        keys = list(signing_keys) if signing_keys is not None else [None] * len(names)
        return {
            name: VehicleLink(url, self.autopilot, backend, sysid, signing_key=key,
                              timing=timing or LinkTiming())
            for name, url, sysid, key in zip(names, self.urls, self.system_ids, keys, strict=False)
        }

    def telemetry(self, index: int) -> list[TelemetrySample]:
        """The flown log of vehicle ``index`` (a copy)."""
        v = self.vehicles[index]
        with v._lock:
            return list(v.log)
