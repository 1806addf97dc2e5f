"""What the service's flight routes use: the vehicle hub, the flight store and runner (on ``app.state.fleet_ops``)."""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import Request

from gcs.flights.runner import FlightRunner
from gcs.flights.settings import FlightSettings
from gcs.flights.store import FlightStore
from gcs.settings import ConfiguredVehicle
from gcs.vehicles.hub import VehicleHub


@dataclass
class FleetOps:
    hub: VehicleHub
    fstore: FlightStore
    runner: FlightRunner
    settings: FlightSettings

    def start(self) -> int:
        """After the migration: registered vehicles into the hub, links open, orphaned flights resumed."""
        for name, spec in self.fstore.registered_vehicles().items():
            if self.hub.get(name) is None:
                self.hub.register(name, ConfiguredVehicle.model_validate(spec))
        self.hub.start()
        return self.runner.start()

    def stop(self) -> None:
        self.runner.stop()
        self.hub.stop()


def fleet_ops(request: Request) -> FleetOps:
    ops: FleetOps = request.app.state.fleet_ops
    return ops
