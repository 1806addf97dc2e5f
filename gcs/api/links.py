"""Which vehicle links the service may open: a deployment decision, never a request's.

A request names a vehicle either by reference (``{"vehicle": "copter-7"}``, a vehicle in the
registry: today the ``vehicles`` setting, later also vehicles registered through the API) or by a
URL that is a registered vehicle's, a ``serial://`` device in ``allowed_serial_devices``, or an IPv4
``HOST:PORT`` inside ``vehicle_networks`` (loopback only by default). Bind-all addresses, ports
outside 1-65535 and host names are refused. ``gcs upload`` (the CLI) does not go through this.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

from gcs.settings import ConfiguredVehicle, ServiceSettings

_HOST_CHARS = re.compile(r"^[A-Za-z0-9.:\[\]-]*$")
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network


class VehicleRegistry(Protocol):
    """Vehicles the operator made known to the service (settings now; ``POST /v1/vehicles`` later)."""

    def get(self, name: str) -> ConfiguredVehicle | None: ...

    def by_url(self, url: str) -> ConfiguredVehicle | None: ...

    def names(self) -> list[str]: ...


class ConfiguredVehicles:
    """The registry of the ``vehicles`` setting."""

    def __init__(self, vehicles: Mapping[str, ConfiguredVehicle]) -> None:
        self._by_name = dict(vehicles)
        self._by_url = {v.url: v for v in vehicles.values()}

    def get(self, name: str) -> ConfiguredVehicle | None:
        return self._by_name.get(name)

    def by_url(self, url: str) -> ConfiguredVehicle | None:
        return self._by_url.get(url)

    def names(self) -> list[str]:
        return sorted(self._by_name)


@dataclass(frozen=True)
class LinkRefusal:
    kind: str  # bad_port | bad_host | bind_all | not_allowed
    message: str


class LinkPolicy:
    """Checks a request's vehicle URL against the deployment's registry, networks and serial devices."""

    def __init__(self, registry: VehicleRegistry, networks: Iterable[IPNetwork], serial_devices: Iterable[str]) -> None:
        self.registry = registry
        self.networks = list(networks)
        self.serial_devices = set(serial_devices)

    @classmethod
    def from_settings(cls, settings: ServiceSettings, registry: VehicleRegistry | None = None) -> LinkPolicy:
        return cls(registry or ConfiguredVehicles(settings.vehicles), settings.security.vehicle_networks,
                   settings.security.allowed_serial_devices)

    def check(self, url: str) -> LinkRefusal | None:
        """None when the service may open ``url``, else why not (the URL's scheme is already checked)."""
        if self.registry.by_url(url) is not None:
            return None
        scheme, _, rest = url.partition("://")
        if scheme == "serial":
            device = rest.rsplit(":", 1)[0]
            if device in self.serial_devices:
                return None
            return LinkRefusal("not_allowed", "serial devices are not accepted unless the operator allowed them "
                               "(allowed_serial_devices)")
        host, sep, port = rest.rpartition(":")
        if not sep or not port.isascii() or not port.isdigit() or not 1 <= int(port) <= 65535:
            shown = port if sep else ""
            return LinkRefusal("bad_port", f"expected {scheme}://HOST:PORT with a port from 1 to 65535 (got {shown!r})")
        if not _HOST_CHARS.match(host):
            return LinkRefusal("bad_host", f"{host!r} is not an IPv4 address")
        bare = host[1:-1] if host.startswith("[") and host.endswith("]") else host
        if bare == "localhost":
            bare = "127.0.0.1"
        try:
            ip = ipaddress.ip_address(bare) if bare else ipaddress.IPv4Address("0.0.0.0")
        except ValueError:
            return LinkRefusal("not_allowed", f"host names ({host!r}) are not accepted: give an IPv4 address "
                               "inside vehicle_networks, or name a configured vehicle")
        if ip.is_unspecified:
            what = "listen on every interface" if scheme == "udpin" else "address every interface"
            return LinkRefusal("bind_all", f"{host or '(empty host)'} would {what}; give the vehicle's own address "
                               "(or a configured vehicle)")
        if ip.version == 6:
            return LinkRefusal("bad_host", "the MAVLink link layer (pymavlink) takes IPv4 HOST:PORT only")
        if not any(ip in net for net in self.networks):
            nets = ", ".join(str(n) for n in self.networks) or "none"
            return LinkRefusal("not_allowed", f"{ip} is outside the networks this service may connect to "
                               f"(vehicle_networks: {nets})")
        return None
