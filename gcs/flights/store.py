"""Persistence of flights: the state machine, per-vehicle progress, flown tracks, events, registered vehicles.

Tables of migration 0003 on the service's own database (``gcs.store.Store``'s engine and sessions). A
running flight carries a lease like jobs and uploads (``gcs.replica``): one replica owns it, renews it,
and a replica that finds it expired (or its owner dead on this host) takes over its monitoring.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, String, Text, or_, select, update
from sqlalchemy.orm import Mapped, mapped_column

from gcs import replica
from gcs.jsontypes import JsonObject
from gcs.store import Base, Leased, Store, log_key, new_id, owned_by

ACTIVE_FLIGHT_STATES = ("starting", "flying", "aborting")
FLIGHT_STATES = ("refused", *ACTIVE_FLIGHT_STATES, "done", "aborted", "failed")


class RegisteredVehicleRow(Base):
    __tablename__ = "registered_vehicles"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    spec: Mapped[JsonObject] = mapped_column(JSON)
    created_at: Mapped[float] = mapped_column(Float)


class FlightRow(Base):
    __tablename__ = "flights"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    mode: Mapped[str] = mapped_column(String(16))
    state: Mapped[str] = mapped_column(String(16), index=True)
    request: Mapped[JsonObject] = mapped_column(JSON)
    vehicles: Mapped[JsonObject] = mapped_column(JSON, default=dict)
    t0: Mapped[float | None] = mapped_column(Float, nullable=True)  # wall time (epoch s) of mission time 0
    time_scale: Mapped[float] = mapped_column(Float, default=1.0)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    report: Mapped[JsonObject | None] = mapped_column(JSON, nullable=True)
    plan: Mapped[str | None] = mapped_column(Text, nullable=True)  # the plan flown now (re-plans replace it)
    created_at: Mapped[float] = mapped_column(Float)
    updated_at: Mapped[float] = mapped_column(Float)
    finished_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    lease_owner: Mapped[str | None] = mapped_column(String(160), nullable=True)
    lease_expires_at: Mapped[float | None] = mapped_column(Float, nullable=True)


class FlightSampleRow(Base):
    __tablename__ = "flight_samples"

    id: Mapped[int] = log_key()
    flight_id: Mapped[str] = owned_by("flights")
    uav: Mapped[str] = mapped_column(String(64))
    t: Mapped[float] = mapped_column(Float)  # mission clock, s
    lat: Mapped[float] = mapped_column(Float)
    lon: Mapped[float] = mapped_column(Float)
    alt: Mapped[float] = mapped_column(Float)  # AMSL
    x: Mapped[float] = mapped_column(Float)  # local ENU of the mission's origin
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    mode: Mapped[str | None] = mapped_column(String(32), nullable=True)
    armed: Mapped[bool | None] = mapped_column(nullable=True)


class FlightEventRow(Base):
    __tablename__ = "flight_events"

    id: Mapped[int] = log_key()
    flight_id: Mapped[str] = owned_by("flights")
    at: Mapped[float] = mapped_column(Float)
    uav: Mapped[str | None] = mapped_column(String(64), nullable=True)
    kind: Mapped[str] = mapped_column(String(32))
    message: Mapped[str] = mapped_column(Text)


@dataclass(frozen=True)
class FlightRecord(Leased):
    id: str
    mission_id: str
    mode: str
    state: str
    request: JsonObject
    vehicles: JsonObject
    t0: float | None
    time_scale: float
    reason: str | None
    report: JsonObject | None
    plan: str | None
    created_at: float
    updated_at: float
    finished_at: float | None


@dataclass(frozen=True)
class Sample:
    uav: str
    t: float
    lat: float
    lon: float
    alt: float
    x: float
    y: float
    z: float
    mode: str | None = None
    armed: bool | None = None


@dataclass(frozen=True)
class Event:
    at: float
    uav: str | None
    kind: str
    message: str
    extra: JsonObject = field(default_factory=dict)


def _record(r: FlightRow) -> FlightRecord:
    return FlightRecord(r.id, r.mission_id, r.mode, r.state, r.request, dict(r.vehicles or {}), r.t0, r.time_scale,
                        r.reason, r.report, r.plan, r.created_at, r.updated_at, r.finished_at,
                        lease_owner=r.lease_owner, lease_expires_at=r.lease_expires_at)


class FlightStore:
    """Every read and write of flights; each method one short transaction on the service's store."""

    def __init__(self, store: Store) -> None:
        self.store = store

    # -- registered vehicles --
    def registered_vehicles(self) -> dict[str, JsonObject]:
        with self.store.session() as s:
            return {r.name: dict(r.spec) for r in s.scalars(select(RegisteredVehicleRow))}

    def add_vehicle(self, name: str, spec: JsonObject) -> None:
        with self.store.session() as s:
            s.merge(RegisteredVehicleRow(name=name, spec=spec, created_at=time.time()))

    # -- flights --
    def add(self, mission_id: str, mode: str, request: JsonObject, vehicles: JsonObject, plan: str,
            time_scale: float, owner: str, lease_s: float) -> FlightRecord:
        now = time.time()
        row = FlightRow(id=new_id(), mission_id=mission_id, mode=mode, state="starting", request=request,
                        vehicles=vehicles, t0=None, time_scale=time_scale, reason=None, report=None, plan=plan,
                        created_at=now, updated_at=now, finished_at=None, lease_owner=owner,
                        lease_expires_at=now + lease_s)
        with self.store.session() as s:
            s.add(row)
        return _record(row)

    def get(self, flight_id: str, mission_id: str | None = None) -> FlightRecord | None:
        with self.store.session() as s:
            r = s.get(FlightRow, flight_id)
            if r is None or (mission_id is not None and r.mission_id != mission_id):
                return None
            return _record(r)

    def of_mission(self, mission_id: str) -> list[FlightRecord]:
        with self.store.session() as s:
            rows = s.scalars(select(FlightRow).where(FlightRow.mission_id == mission_id)
                             .order_by(FlightRow.created_at))
            return [_record(r) for r in rows]

    def update(self, flight_id: str, owner: str | None = None,
               **fields: Any) -> bool:  # Any: values of FlightRow's columns, by column name
        """Write ``fields``; with ``owner``, only while this replica holds the flight (a fenced write)."""
        fields["updated_at"] = time.time()
        q = update(FlightRow).where(FlightRow.id == flight_id)
        if owner is not None:
            q = q.where(FlightRow.lease_owner == owner)
        with self.store.session() as s:
            return bool(s.execute(q.values(**fields)).rowcount)  # type: ignore[attr-defined]

    def renew(self, owner: str, flight_ids: Sequence[str], lease_s: float) -> set[str]:
        """Renew this replica's leases; returns the flights it still holds."""
        if not flight_ids:
            return set()
        now = time.time()
        with self.store.session() as s:
            s.execute(update(FlightRow).where(FlightRow.id.in_(flight_ids), FlightRow.lease_owner == owner)
                      .values(lease_expires_at=now + lease_s))
            rows = s.scalars(select(FlightRow.id).where(FlightRow.id.in_(flight_ids), FlightRow.lease_owner == owner))
            return set(rows)

    def claim_orphans(self, owner: str, lease_s: float) -> list[FlightRecord]:
        """Active flights whose lease ran out or whose owner died on this host, now held by ``owner``."""
        now = time.time()
        claimed: list[FlightRecord] = []
        with self.store.session() as s:
            rows = s.scalars(select(FlightRow).where(FlightRow.state.in_(ACTIVE_FLIGHT_STATES),
                                                     or_(FlightRow.lease_owner.is_(None),
                                                         FlightRow.lease_owner != owner)))
            for r in list(rows):
                held_by = r.lease_owner
                if held_by is not None and (r.lease_expires_at or 0) > now and not replica.gone_here(held_by):
                    continue
                held = FlightRow.lease_owner.is_(None) if held_by is None else FlightRow.lease_owner == held_by
                done = s.execute(update(FlightRow).where(FlightRow.id == r.id, held)
                                 .values(lease_owner=owner, lease_expires_at=now + lease_s, updated_at=now))
                if done.rowcount:  # type: ignore[attr-defined]  # another replica may have been quicker
                    r.lease_owner = owner
                    claimed.append(_record(r))
        return claimed

    # -- tracks and events --
    def add_samples(self, flight_id: str, samples: Sequence[Sample]) -> None:
        if not samples:
            return
        with self.store.session() as s:
            s.add_all([FlightSampleRow(flight_id=flight_id, uav=p.uav, t=p.t, lat=p.lat, lon=p.lon, alt=p.alt,
                                       x=p.x, y=p.y, z=p.z, mode=p.mode, armed=p.armed) for p in samples])

    def samples(self, flight_id: str, since_id: int = 0) -> list[tuple[int, Sample]]:
        with self.store.session() as s:
            rows = s.scalars(select(FlightSampleRow).where(FlightSampleRow.flight_id == flight_id,
                                                           FlightSampleRow.id > since_id)
                             .order_by(FlightSampleRow.id))
            return [(r.id, Sample(r.uav, r.t, r.lat, r.lon, r.alt, r.x, r.y, r.z, r.mode, r.armed)) for r in rows]

    def add_event(self, flight_id: str, uav: str | None, kind: str, message: str) -> None:
        with self.store.session() as s:
            s.add(FlightEventRow(flight_id=flight_id, at=time.time(), uav=uav, kind=kind, message=message))

    def events(self, flight_id: str) -> list[Event]:
        with self.store.session() as s:
            rows = s.scalars(select(FlightEventRow).where(FlightEventRow.flight_id == flight_id)
                             .order_by(FlightEventRow.id))
            return [Event(r.at, r.uav, r.kind, r.message) for r in rows]
