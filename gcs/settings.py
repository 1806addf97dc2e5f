"""The service's settings: nested sections, from the environment (``GCS_*``, ``DATABASE_URL``) over a TOML file
over defaults.

``gcs serve --config FILE`` names the TOML file (also ``GCS_CONFIG``); every field can also be set from the
environment, which wins, so a container is configured without a file. Sections are TOML tables
(``[planning]``, ``[uploads]``, ``[limits]``, ``[security]``, ``[replicas]``) and environment variables with
``__`` between the parts (``GCS_PLANNING__WORKERS=4``). The flat names of before the sections
(``plan_workers`` / ``GCS_PLAN_WORKERS``, ...: ``LEGACY_NAMES``) are public and still accepted, in the TOML
file, the environment and keyword arguments alike. ``planning.planner`` is the deployment's
``PlannerSettings``: the jobs pass it to ``plan_mission``, which applies each mission's own block once.
"""

from __future__ import annotations

import hashlib
import ipaddress
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import platformdirs
from pydantic import AliasChoices, BaseModel, ConfigDict, Field, IPvAnyNetwork, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from gcs.flights.settings import FlightSettings
from gcs.jsontypes import JsonObject
from planner.settings import PlannerSettings
from planner.validation import Limits

_DATA_DIR = Path(platformdirs.user_data_dir("uav-mission-planner"))


def hash_api_key(key: str) -> str:
    """The at-rest form of an API key: ``sha256:<hex>`` (keys are random tokens, so no slow KDF)."""
    return "sha256:" + hashlib.sha256(key.encode()).hexdigest()


def is_loopback(host: str) -> bool:
    """Whether binding to ``host`` only serves this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class _Section(BaseModel):
    """A settings table: unknown keys are refused, and a validated section is never changed afterwards."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class ConfiguredVehicle(_Section):
    """A vehicle the operator made known to the service: requests name it, the link is the operator's."""

    url: str = Field(description="Any link gcs.mavlink opens (udpin://0.0.0.0:14550 too: the operator chose it).")
    autopilot: Literal["px4", "ardupilot"] | None = None
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    system_id: int = Field(1, ge=1, le=255)
    signing_key: str | None = Field(None, description="Name of a key in security.signing_keys.")

    @field_validator("url")
    @classmethod
    def _parses(cls, v: str) -> str:
        from gcs.mavlink.transport import parse_url  # the link layer's own parser: what it opens, it accepts

        parse_url(v)
        return v


class PlanningSettings(_Section):
    """Planning jobs: how many run, where their paths are kept, and the planner settings they use."""

    workers: int = Field(2, ge=1, le=64, description="Plans run at once, each in its own process.")
    stage1_workers: int = Field(1, ge=1, le=256, description="Processes each plan's stage 1 may use.")
    nice: int = Field(10, ge=0, le=19, description="Nice increment of planning processes (API first).")
    idle_class: bool = Field(
        True, description="Run planning processes in Linux's SCHED_IDLE class: any request that wakes the API "
        "preempts them at once (nice applies where the class does not exist).",
    )
    queue_limit: int = Field(64, ge=1, le=100000, description="Queued plans accepted before 429.")
    resume_interrupted: bool = Field(True, description="Re-run plans interrupted by a crash (else fail).")
    max_attempts: int = Field(3, ge=1, le=10, description="Starts of one plan before it fails 'interrupted'.")
    path_db_dir: Path = Field(
        default_factory=lambda: _DATA_DIR / "pathdb", description="Stage-1 path database shared by missions."
    )
    dask_scheduler: str | None = Field(
        None, pattern=r"^(tcp|tls)://\S+$",
        description="Dask scheduler address (tcp://HOST:PORT): each whole plan job runs on that cluster.",
    )
    planner: PlannerSettings = Field(
        default_factory=PlannerSettings,
        description="The deployment's planner settings (keys as in configs/planner.toml); a mission's own "
        "'planner' block overrides any of them.",
    )


class UploadSettings(_Section):
    """Uploads to vehicles: how many at once, how long and how often a vehicle is tried."""

    workers: int = Field(4, ge=1, le=64, description="Uploads run at once (threads: I/O bound).")
    timeout: float = Field(60.0, gt=0, le=3600, description="Seconds per vehicle upload + verify.")
    attempts: int = Field(
        2, ge=1, le=5,
        description="Tries per vehicle when a transfer fails (uploads are atomic and verified, so a retry is safe).",
    )
    home_limit: float | None = Field(
        20.0, gt=0, le=100_000,
        description="Metres: a vehicle whose HOME_POSITION is farther than this from the plan's depot is refused "
                    "before anything is written (null: not checked).",
    )


def _validator_limit(name: str, description: str) -> Any:  # Any: pydantic's Field() returns Any, as this does
    """A limit the validator enforces, with the default and bound of ``planner.validation.Limits`` (one source)."""
    return FieldInfo.merge_field_infos(Limits.model_fields[name], description=description)


class LimitSettings(_Section):
    """What one request or client may ask of the service."""

    max_body_bytes: int = Field(8 * 1024 * 1024, ge=1024, description="Largest accepted request body.")
    max_tasks: int = _validator_limit("max_tasks", "Largest mission accepted: tasks.")
    max_uavs: int = _validator_limit("max_uavs", "Largest fleet accepted.")
    max_obstacles: int = _validator_limit("max_obstacles", "Most obstacles accepted.")
    max_mesh_faces: int = _validator_limit("max_mesh_faces", "Most mesh faces accepted over all meshes.")
    max_streams_per_client: int = Field(
        32, ge=1, le=100_000, description="Event streams open at once per client (API key, else address); then 429."
    )
    header_timeout: float = Field(
        10.0, gt=0, le=3600, description="Seconds a connection may take to send a request's headers (then closed)."
    )
    body_timeout: float = Field(
        20.0, gt=0, le=3600, description="Seconds a client has to send a request's whole body (then 408)."
    )


class SecuritySettings(_Section):
    """Who may call the service and which links a request may make it open."""

    api_key_hashes: list[str] = Field(
        default_factory=list, description="Accepted API keys as 'sha256:<hex>' (see `gcs serve --hash-key`)."
    )
    cors_origins: list[str] = Field(default_factory=list, description="Allowed CORS origins (none: closed).")
    signing_keys: dict[str, str] = Field(
        default_factory=dict, description="MAVLink 2 signing keys by reference name, 64 hex digits each."
    )
    allowed_serial_devices: list[str] = Field(
        default_factory=list, description="serial:// devices a request may name (none by default)."
    )
    vehicle_networks: list[IPvAnyNetwork] = Field(
        default_factory=lambda: [ipaddress.ip_network("127.0.0.0/8")],
        description="IPv4 networks a request's vehicle URL may point into (default: loopback only).",
    )

    @field_validator("api_key_hashes")
    @classmethod
    def _hashed(cls, v: list[str]) -> list[str]:
        for h in v:
            if not (h.startswith("sha256:") and len(h) == 71 and all(c in "0123456789abcdef" for c in h[7:])):
                raise ValueError("each API key must be given hashed, as 'sha256:' + 64 lowercase hex digits")
        return v

    @field_validator("signing_keys")
    @classmethod
    def _keys(cls, v: dict[str, str]) -> dict[str, str]:
        for name, key in v.items():
            try:
                ok = len(bytes.fromhex(key)) == 32
            except ValueError:
                ok = False
            if not ok:
                raise ValueError(f"signing key {name!r} must be 64 hex digits (32 bytes)")
        return v

    @field_validator("vehicle_networks", mode="before")
    @classmethod
    def _networks(cls, v: object) -> object:
        for net in v if isinstance(v, list) else []:
            try:
                ipaddress.ip_network(str(net))
            except ValueError as exc:
                raise ValueError(f"vehicle_networks: {net!r} is not a network ({exc})") from None
        return v


class ReplicaSettings(_Section):
    """Several replicas on one database (issue 17; docs/service.md "Replicas")."""

    lease_seconds: float = Field(
        30.0, ge=1, le=3600,
        description="How long a replica's hold on a running plan or upload lasts without a heartbeat; after it "
        "another replica takes the work over.",
    )
    heartbeat_seconds: float = Field(
        5.0, gt=0, le=1200, description="How often a replica renews its leases (well under lease_seconds)."
    )

    @model_validator(mode="after")
    def _heartbeat_inside_lease(self) -> ReplicaSettings:
        if self.heartbeat_seconds * 2 > self.lease_seconds:
            raise ValueError(f"heartbeat_seconds ({self.heartbeat_seconds}) must be at most half of lease_seconds "
                             f"({self.lease_seconds}): one late heartbeat must not lose the lease")
        return self


SECTIONS: dict[str, type[_Section]] = {
    "planning": PlanningSettings, "uploads": UploadSettings, "limits": LimitSettings,
    "security": SecuritySettings, "replicas": ReplicaSettings,
}

def _section(section: str, *same: str, **renamed: str) -> dict[str, tuple[str, str]]:
    """Flat names of one section: ``same`` kept their name, ``renamed`` maps old name -> field."""
    return {**{name: (section, name) for name in same}, **{old: (section, new) for old, new in renamed.items()}}


LEGACY_NAMES: dict[str, tuple[str, str]] = {
    **_section("planning", "stage1_workers", "queue_limit", "resume_interrupted", "max_attempts", "path_db_dir",
               "dask_scheduler", plan_workers="workers", plan_nice="nice", plan_idle_class="idle_class"),
    **_section("uploads", upload_workers="workers", upload_timeout="timeout", upload_attempts="attempts",
               upload_home_limit="home_limit"),
    **_section("limits", *LimitSettings.model_fields),
    **_section("security", *SecuritySettings.model_fields),
    **_section("replicas", *ReplicaSettings.model_fields),
}
"""The flat setting names of before the sections (public: README, docs/service.md) -> (section, field)."""


def nest_legacy(data: Mapping[str, object]) -> dict[str, object]:
    """``data`` with every flat legacy key moved into its section (a key given both ways: the section's wins)."""
    out = {k: v for k, v in data.items() if k not in LEGACY_NAMES}
    for old, (section, new) in LEGACY_NAMES.items():
        if old not in data:
            continue
        current = out.get(section)
        table = dict(current) if isinstance(current, Mapping) else {}
        table.setdefault(new, data[old])
        out[section] = table
    return out


class _Nested(PydanticBaseSettingsSource):
    """One of pydantic-settings' sources with its legacy flat keys moved into their sections."""

    def __init__(self, inner: PydanticBaseSettingsSource) -> None:
        super().__init__(inner.settings_cls)
        self.inner = inner

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:  # Any: pydantic's API
        return self.inner.get_field_value(field, field_name)

    def __call__(self) -> JsonObject:  # raw configuration values, validated by the model
        return nest_legacy(self.inner())


class _NestedToml(TomlConfigSettingsSource):
    """The TOML file, its legacy flat keys moved into their sections."""

    def __call__(self) -> JsonObject:  # raw configuration values, validated by the model
        return nest_legacy(super().__call__())


class _LegacyEnvironment(PydanticBaseSettingsSource):
    """``GCS_<FLAT_NAME>`` environment variables (``GCS_PLAN_WORKERS``, ...), read into their sections."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:  # Any: pydantic's API
        return None, field_name, False

    def __call__(self) -> JsonObject:  # raw environment strings (JSON for lists and tables)
        env = {k.upper(): v for k, v in os.environ.items()}
        out: dict[str, dict[str, object]] = {}
        for old, (section, new) in LEGACY_NAMES.items():
            name = f"GCS_{old.upper()}"
            raw = env.get(name)
            if raw is None:
                continue
            field = SECTIONS[section].model_fields[new]
            try:
                value = json.loads(raw) if self.field_is_complex(field) else raw
            except json.JSONDecodeError as exc:
                raise ValueError(f"{name}: not valid JSON ({exc})") from None
            out.setdefault(section, {})[new] = value
        return out


class ServiceSettings(BaseSettings):
    """Everything ``gcs serve`` needs; defaults run a loopback service on a SQLite file."""

    model_config = SettingsConfigDict(
        env_prefix="GCS_", env_nested_delimiter="__", extra="forbid", populate_by_name=True, frozen=True
    )

    host: str = Field("127.0.0.1", description="Address to bind; anything but loopback needs API keys.")
    port: int = Field(8000, ge=0, le=65535, description="TCP port (0: any free port).")
    public_url: str | None = Field(None, description="Base URL used in links (default: http://host:port).")
    log_level: str = Field("info", pattern=r"^(critical|error|warning|info|debug)$")
    database_url: str = Field(
        default_factory=lambda: f"sqlite:///{_DATA_DIR / 'gcs.sqlite3'}",
        validation_alias=AliasChoices("DATABASE_URL", "GCS_DATABASE_URL", "database_url"),
        description="SQLAlchemy URL: a SQLite file by default, postgresql+psycopg://... for PostgreSQL.",
    )
    database_schema: str | None = Field(
        None, pattern=r"^[a-z_][a-z0-9_]{0,62}$", description="PostgreSQL schema to use (default: public)."
    )
    vehicles: dict[str, ConfiguredVehicle] = Field(
        default_factory=dict,
        description="Vehicles by name that upload requests may name ({'vehicle': NAME}); their links may be "
        "anything the link layer opens (the service's vehicle registry; API registration plugs in beside it).",
    )
    planning: PlanningSettings = Field(default_factory=PlanningSettings)
    uploads: UploadSettings = Field(default_factory=UploadSettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    security: SecuritySettings = Field(default_factory=SecuritySettings)
    replicas: ReplicaSettings = Field(default_factory=ReplicaSettings)
    flights: FlightSettings = Field(default_factory=FlightSettings, description="Flight operations (docs/flights.md).")

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: object) -> object:
        """Flat legacy names given straight to the model (``model_validate``) land in their sections too."""
        return nest_legacy(data) if isinstance(data, Mapping) else data

    @field_validator("vehicles")
    @classmethod
    def _vehicle_names(cls, v: dict[str, ConfiguredVehicle]) -> dict[str, ConfiguredVehicle]:
        for name in v:
            if not (1 <= len(name) <= 64 and name.isprintable()):
                raise ValueError(f"vehicle name {name!r} must be 1 to 64 printable characters")
        return v

    @model_validator(mode="after")
    def _vehicle_keys(self) -> ServiceSettings:
        for name, vehicle in self.vehicles.items():
            if vehicle.signing_key is not None and vehicle.signing_key not in self.security.signing_keys:
                raise ValueError(f"vehicle {name!r} names signing key {vehicle.signing_key!r}, which is not in "
                                 "security.signing_keys")
        return self

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Keyword arguments, then ``GCS_*`` (nested, then the flat legacy names), then the TOML file."""
        toml = settings_cls.model_config.get("toml_file") or os.environ.get("GCS_CONFIG")
        sources: list[PydanticBaseSettingsSource] = [
            _Nested(init_settings), env_settings, _LegacyEnvironment(settings_cls)
        ]
        if toml:
            sources.append(_NestedToml(settings_cls, toml_file=Path(str(toml))))
        return tuple(sources)

    @property
    def auth_required(self) -> bool:
        """Keys are checked whenever any are configured (and must be when not on loopback)."""
        return bool(self.security.api_key_hashes)

    def check_exposure(self) -> None:
        """Refuse to serve beyond this machine without API keys."""
        if not is_loopback(self.host) and not self.security.api_key_hashes:
            raise ValueError(
                f"host {self.host!r} is not loopback: set security.api_key_hashes (GCS_SECURITY__API_KEY_HASHES, "
                "or GCS_API_KEY_HASHES) so requests need 'Authorization: Bearer <key>'"
            )

    def base_url(self, port: int | None = None) -> str:
        """The URL links point at: ``public_url``, else this service's own address."""
        if self.public_url:
            return self.public_url.rstrip("/")
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{port or self.port}"


def load_settings(config: Path | None = None, **overrides: object) -> ServiceSettings:
    """Settings from an optional TOML file, the environment and explicit overrides (highest first)."""
    if config is None:
        return ServiceSettings(**overrides)  # type: ignore[arg-type]  # keyword overrides are validated
    if not config.is_file():
        raise ValueError(f"config file {config} does not exist")

    class FromFile(ServiceSettings):
        model_config = SettingsConfigDict(**{**ServiceSettings.model_config, "toml_file": config})

    return FromFile(**overrides)  # type: ignore[arg-type]
