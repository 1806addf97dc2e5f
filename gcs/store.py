"""Persistence of missions, plans, planning jobs and uploads (SQLAlchemy 2; SQLite or PostgreSQL).

The database is the source of truth for every state the API shows: the job runner reads queued work
from it and writes progress to it, so a restart finds everything that was accepted. Several replicas
may share one database: a running job or upload carries a lease (owner id + expiry) that its replica
renews; every write of a running job is fenced by the owner, and an expired lease is taken over.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import threading
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

from sqlalchemy import (
    JSON,
    Boolean,
    ColumnElement,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    bindparam,
    create_engine,
    event,
    func,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, MappedColumn, Session, aliased, mapped_column, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry

from gcs.jsontypes import JsonObject

JOB_STATES = ("queued", "planning", "done", "failed", "cancelled")
UPLOAD_STATES = ("queued", "running", "done", "failed")
ACTIVE_JOB_STATES = ("queued", "planning")


class PartState(TypedDict):
    """One plan type's result on a vehicle (``gcs.mavlink.states.PartResult`` as JSON)."""

    state: str
    reason: str | None


class VehicleState(TypedDict, total=False):
    """One vehicle's upload as its row records it (JSON; written by gcs.jobs, read as the API's ``VehicleUpload``)."""

    state: str  # a gcs.mavlink.states.VehicleActivity while it runs, then its UploadState
    phase: str
    done: int
    total: int
    items_sent: int
    items_verified: int
    items_total: int
    mission_items: int
    fence_items: int
    rally_items: int
    error: str | None
    seconds: float
    url: str | None
    attempts: int
    parts: dict[str, PartState]
    notes: list[str]


class Base(DeclarativeBase):
    pass


def log_key() -> MappedColumn[Any]:  # Any: the column's Python type is the annotation it is assigned to
    """A log table's own counter (a job run, a flight sample or event), as ``migrations.columns.log_of``."""
    return mapped_column(Integer, primary_key=True, autoincrement=True)


def owned_by(parent: str) -> MappedColumn[Any]:  # Any: as log_key
    """The indexed key of the ``parent`` row a row belongs to, deleted with it (``migrations.columns.owned``)."""
    return mapped_column(ForeignKey(f"{parent}.id", ondelete="CASCADE"), index=True)


def optional(kind: Any) -> MappedColumn[Any]:  # Any: a SQLAlchemy column type (class or instance), as log_key
    """A column that may be NULL (a value not known yet: a lease's holder, when a run ended, ...)."""
    return mapped_column(kind, nullable=True)


class MissionRow(Base):
    __tablename__ = "missions"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    idempotency_key: Mapped[str | None] = mapped_column(String(200), unique=True, nullable=True)
    body_hash: Mapped[str] = mapped_column(String(64))
    world_key: Mapped[str] = mapped_column(String(64), index=True)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[float] = mapped_column(Float)


class _MissionWork:
    """The columns a planning job and an upload share: whose work it is, where it is, and who holds it."""

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    state: Mapped[str] = mapped_column(String(16), index=True)
    reason: Mapped[str | None] = optional(Text)
    created_at: Mapped[float] = mapped_column(Float)
    finished_at: Mapped[float | None] = optional(Float)
    updated_at: Mapped[float] = mapped_column(Float)
    lease_owner: Mapped[str | None] = optional(String(160))
    lease_expires_at: Mapped[float | None] = optional(Float)


class JobRow(_MissionWork, Base):
    __tablename__ = "jobs"

    stage: Mapped[str | None] = optional(String(32))
    stage_index: Mapped[int] = mapped_column(Integer, default=0)
    done: Mapped[int] = mapped_column(Integer, default=0)
    total: Mapped[int] = mapped_column(Integer, default=0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    stage_seconds: Mapped[dict[str, float]] = mapped_column(JSON, default=dict)
    started_at: Mapped[float | None] = optional(Float)

    __table_args__ = (Index("ix_jobs_state_created_at", "state", "created_at"),)


class JobRunRow(Base):
    """One start of a planning job: which replica ran which attempt, and how that run ended."""

    __tablename__ = "job_runs"

    id: Mapped[int] = log_key()
    job_id: Mapped[str] = owned_by("jobs")
    attempt: Mapped[int] = mapped_column(Integer)
    owner: Mapped[str | None] = optional(String(160))
    started_at: Mapped[float] = mapped_column(Float)
    ended_at: Mapped[float | None] = optional(Float)
    outcome: Mapped[str | None] = optional(String(16))


class PlanRow(Base):
    __tablename__ = "plans"

    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), primary_key=True)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[float] = mapped_column(Float)


class UploadRow(_MissionWork, Base):
    __tablename__ = "uploads"

    request: Mapped[JsonObject] = mapped_column(JSON)  # the upload request as accepted
    vehicles: Mapped[dict[str, VehicleState]] = mapped_column(JSON, default=dict)


@dataclass(frozen=True)
class MissionSummary:
    """A mission without its body (what status and listings need)."""

    id: str
    name: str
    idempotency_key: str | None
    created_at: float


@dataclass(frozen=True)
class MissionRecord(MissionSummary):
    body: str


@dataclass(frozen=True, kw_only=True)
class Leased:
    """The lease a record of running work carries (jobs here, flights in gcs.flights.store): holder and expiry."""

    lease_owner: str | None = None
    lease_expires_at: float | None = None


@dataclass(frozen=True)
class JobRecord(Leased):
    id: str
    mission_id: str
    state: str
    stage: str | None
    stage_index: int
    done: int
    total: int
    reason: str | None
    attempts: int
    cancel_requested: bool
    stage_seconds: dict[str, float]
    created_at: float
    started_at: float | None
    finished_at: float | None
    updated_at: float


@dataclass(frozen=True)
class JobRun:
    """A row of ``job_runs``."""

    job_id: str
    attempt: int
    owner: str | None
    started_at: float
    ended_at: float | None
    outcome: str | None


@dataclass(frozen=True)
class UploadRecord:
    id: str
    mission_id: str
    state: str
    request: JsonObject
    vehicles: dict[str, VehicleState]
    reason: str | None
    created_at: float
    finished_at: float | None
    updated_at: float
    lease_owner: str | None = None


_JOB_COLUMNS = [c for c in JobRow.__table__.columns]
_latest = aliased(JobRow)
_LATEST_JOB_ID = (
    select(_latest.id).where(_latest.mission_id == MissionRow.id)
    .order_by(_latest.created_at.desc()).limit(1).correlate(MissionRow).scalar_subquery()
)
_SUMMARY_SELECT = (
    select(MissionRow.id, MissionRow.name, MissionRow.idempotency_key, MissionRow.created_at, *_JOB_COLUMNS)
    .select_from(MissionRow).join(JobRow, JobRow.id == _LATEST_JOB_ID)
)
_STATUS = _SUMMARY_SELECT.where(MissionRow.id == bindparam("mid"))
_STATUSES = _SUMMARY_SELECT.where(MissionRow.id.in_(bindparam("mids", expanding=True)))
_LIST = (
    _SUMMARY_SELECT.order_by(MissionRow.created_at.desc(), MissionRow.id)
    .limit(bindparam("limit")).offset(bindparam("offset"))
)


def _summary_and_job(r: Any) -> tuple[MissionSummary, JobRecord]:  # Any: a SQLAlchemy result row
    """A row of _SUMMARY_SELECT: four mission columns, then every jobs column in table order."""
    m = MissionSummary(r[0], r[1], r[2], r[3])
    j = dict(zip((c.name for c in _JOB_COLUMNS), r[4:], strict=True))
    return m, JobRecord(
        j["id"], j["mission_id"], j["state"], j["stage"], j["stage_index"], j["done"], j["total"], j["reason"],
        j["attempts"], bool(j["cancel_requested"]), dict(j["stage_seconds"] or {}), j["created_at"],
        j["started_at"], j["finished_at"], j["updated_at"], lease_owner=j["lease_owner"],
        lease_expires_at=j["lease_expires_at"],
    )


class IdempotencyConflict(Exception):
    """The Idempotency-Key was used before with a different mission body."""


def _job(r: JobRow) -> JobRecord:
    return JobRecord(
        r.id, r.mission_id, r.state, r.stage, r.stage_index, r.done, r.total, r.reason, r.attempts,
        r.cancel_requested, dict(r.stage_seconds or {}), r.created_at, r.started_at, r.finished_at,
        r.updated_at, lease_owner=r.lease_owner, lease_expires_at=r.lease_expires_at,
    )


def _upload(r: UploadRow) -> UploadRecord:
    return UploadRecord(
        r.id, r.mission_id, r.state, dict(r.request), dict(r.vehicles or {}), r.reason, r.created_at,
        r.finished_at, r.updated_at, r.lease_owner,
    )


def _mission(r: MissionRow) -> MissionRecord:
    return MissionRecord(r.id, r.name, r.idempotency_key, r.created_at, r.body)


def world_key(mission: JsonObject) -> str:
    """Missions over the same world (bounds, margin, obstacles) share stage-1 paths."""
    world = {k: mission.get(k) for k in ("bounds", "safety_margin", "obstacles")}
    return hashlib.sha256(json.dumps(world, sort_keys=True).encode()).hexdigest()


def _canonical(body: JsonObject) -> tuple[str, str]:
    raw = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return raw, hashlib.sha256(raw.encode()).hexdigest()


def new_id() -> str:
    return uuid.uuid4().hex


def make_engine(url: str, schema: str | None = None) -> Engine:
    """An engine for ``url``: SQLite in WAL mode (readers never wait for the writer), or PostgreSQL."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: DBAPIConnection, _record: ConnectionPoolEntry) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        return engine
    connect_args: dict[str, str] = {}
    if schema:
        connect_args["options"] = f"-csearch_path={schema}"
    return create_engine(url, connect_args=connect_args, pool_size=10, max_overflow=20, pool_pre_ping=True)


class Store:
    """All reads and writes of the service; every method is one short transaction."""

    def __init__(self, url: str, schema: str | None = None) -> None:
        self.url = url
        self.schema = schema
        self.engine = make_engine(url, schema)
        self._session = sessionmaker(self.engine, expire_on_commit=False)
        is_sqlite = self.engine.dialect.name == "sqlite"
        self._row_locks = not is_sqlite  # SELECT ... FOR UPDATE SKIP LOCKED (PostgreSQL)
        self._write_lock: contextlib.AbstractContextManager[object] = (
            threading.RLock() if is_sqlite else contextlib.nullcontext()
        )

    @contextmanager
    def session(self) -> Iterator[Session]:
        # SQLite has one writer at a time; queueing writers on a lock here replaces its busy-wait
        # polling (sleeps of up to 100 ms) with a prompt hand-over. The hot reads do not take it.
        with self._write_lock, self._session.begin() as s:
            yield s

    def migrate(self) -> None:
        """Bring the schema to the newest Alembic revision (run on every start)."""
        from alembic import command
        from alembic.config import Config

        here = Path(__file__).parent
        cfg = Config(str(here / "alembic.ini"))
        cfg.set_main_option("script_location", str(here / "migrations"))
        with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":  # replicas starting together migrate one after the other
                conn.execute(text("SELECT pg_advisory_xact_lock(1701700002)"))
            if self.schema and conn.dialect.name == "postgresql":
                conn.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{self.schema}"'))
                conn.execute(text(f'SET search_path TO "{self.schema}"'))
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")

    def close(self) -> None:
        self.engine.dispose()

    # -- missions ---------------------------------------------------------------------------

    def add_mission(
        self, body: JsonObject, name: str, idempotency_key: str | None = None
    ) -> tuple[MissionRecord, JobRecord, bool]:
        """Store a mission and its queued planning job; returns (mission, job, created).

        With an ``idempotency_key`` seen before, returns the earlier mission and ``created=False``.
        """
        raw, digest = _canonical(body)
        if idempotency_key is not None:
            found = self._by_idempotency_key(idempotency_key, digest)
            if found is not None:
                return (*found, False)
        now = time.time()
        mid = new_id()
        m = MissionRow(
            id=mid, name=name, idempotency_key=idempotency_key, body_hash=digest,
            world_key=world_key(body), body=raw, created_at=now,
        )
        j = JobRow(
            id=new_id(), mission_id=mid, state="queued", stage=None, stage_index=0, done=0, total=0,
            attempts=0, cancel_requested=False, stage_seconds={}, created_at=now, updated_at=now,
        )
        try:
            with self.session() as s:
                s.add(m)
                s.flush()
                s.add(j)
        except IntegrityError:
            if idempotency_key is None:
                raise
            found = self._by_idempotency_key(idempotency_key, digest)  # a concurrent retry won the race
            if found is None:
                raise
            return (*found, False)
        return _mission(m), _job(j), True

    def find_idempotent(self, key: str, body: JsonObject) -> tuple[MissionRecord, JobRecord] | None:
        """The mission stored earlier under ``key``; IdempotencyConflict if its body differs."""
        return self._by_idempotency_key(key, _canonical(body)[1])

    def _by_idempotency_key(self, key: str, digest: str) -> tuple[MissionRecord, JobRecord] | None:
        with self.session() as s:
            row = s.scalars(select(MissionRow).where(MissionRow.idempotency_key == key)).first()
            if row is None:
                return None
            if row.body_hash != digest:
                raise IdempotencyConflict(key)
            job = self._latest_job(s, row.id)
            return _mission(row), _job(job)

    def get_mission(self, mission_id: str) -> MissionRecord | None:
        with self.session() as s:
            row = s.get(MissionRow, mission_id)
            return None if row is None else _mission(row)

    def world_of(self, mission_id: str) -> str | None:
        with self.session() as s:
            return s.scalar(select(MissionRow.world_key).where(MissionRow.id == mission_id))

    def list_missions(self, limit: int = 50, offset: int = 0) -> list[tuple[MissionSummary, JobRecord]]:
        """Newest first, each with its latest planning job (one query, bodies not read)."""
        with self.engine.connect() as conn:
            rows = conn.execute(_LIST, {"limit": limit, "offset": offset}).all()
        return [_summary_and_job(r) for r in rows]

    def count_missions(self) -> int:
        with self.session() as s:
            return int(s.scalar(select(func.count()).select_from(MissionRow)) or 0)

    # -- planning jobs -----------------------------------------------------------------------

    @staticmethod
    def _latest_job(s: Session, mission_id: str) -> JobRow:
        job = s.scalars(
            select(JobRow).where(JobRow.mission_id == mission_id).order_by(JobRow.created_at.desc()).limit(1)
        ).first()
        assert job is not None, f"mission {mission_id} has no job"
        return job

    def job_of(self, mission_id: str) -> JobRecord | None:
        with self.session() as s:
            if s.get(MissionRow, mission_id) is None:
                return None
            return _job(self._latest_job(s, mission_id))

    def mission_status(self, mission_id: str) -> tuple[MissionSummary, JobRecord] | None:
        """The mission (without its body) and its latest job in one prepared query: the API's hot read."""
        with self.engine.connect() as conn:
            r = conn.execute(_STATUS, {"mid": mission_id}).first()
        return None if r is None else _summary_and_job(r)

    def mission_statuses(self, mission_ids: Sequence[str]) -> dict[str, tuple[MissionSummary, JobRecord]]:
        """``mission_status`` of many missions in one query per 500 (the event streams' shared reader)."""
        out: dict[str, tuple[MissionSummary, JobRecord]] = {}
        ids = list(mission_ids)
        with self.engine.connect() as conn:
            for k in range(0, len(ids), 500):
                for r in conn.execute(_STATUSES, {"mids": ids[k : k + 500]}):
                    out[r[0]] = _summary_and_job(r)
        return out

    def count_jobs(self, states: Sequence[str]) -> int:
        with self.session() as s:
            return int(s.scalar(select(func.count()).select_from(JobRow).where(JobRow.state.in_(states))) or 0)

    def jobs_by_state(self) -> dict[str, int]:
        with self.session() as s:
            rows = s.execute(select(JobRow.state, func.count()).group_by(JobRow.state)).all()
        counts = dict.fromkeys(JOB_STATES, 0)
        counts.update({state: int(n) for state, n in rows})
        return counts

    def claim_next_job(self, owner: str | None = None, lease_s: float | None = None) -> JobRecord | None:
        """Move the oldest queued job to 'planning' (attempts + 1) under ``owner``'s lease and return it.

        Replicas claiming at once never get the same job: on PostgreSQL the candidate row is locked with
        ``FOR UPDATE SKIP LOCKED`` (a locked row is skipped, not waited for); on SQLite, one writer at a
        time, the ``UPDATE ... WHERE state = 'queued'`` is the atomic test-and-set. Each claim is a
        ``job_runs`` row.
        """
        for _ in range(3):  # on SQLite another process may win the row between the read and the update
            with self.session() as s:
                q = select(JobRow).where(JobRow.state == "queued").order_by(JobRow.created_at, JobRow.id).limit(1)
                if self._row_locks:
                    q = q.with_for_update(skip_locked=True)
                row = s.scalars(q).first()
                if row is None:
                    return None
                now = time.time()
                claimed = s.execute(
                    update(JobRow)
                    .where(JobRow.id == row.id, JobRow.state == "queued")
                    .values(state="planning", attempts=JobRow.attempts + 1, started_at=now, updated_at=now,
                            lease_owner=owner, lease_expires_at=None if lease_s is None else now + lease_s)
                )
                if claimed.rowcount != 1:  # type: ignore[attr-defined]
                    continue
                s.refresh(row)
                s.add(JobRunRow(job_id=row.id, attempt=row.attempts, owner=owner, started_at=now))
                return _job(row)
        return None

    def renew_job_leases(self, owner: str, job_ids: Sequence[str], lease_s: float) -> set[str]:
        """Extend ``owner``'s leases on ``job_ids`` by ``lease_s`` from now; returns the ids it still holds."""
        if not job_ids:
            return set()
        ids = list(job_ids)
        mine = (JobRow.id.in_(ids), JobRow.lease_owner == owner, JobRow.state == "planning")
        with self.session() as s:  # one statement: the heartbeat must stay cheap on a loaded database
            res = s.execute(update(JobRow).where(*mine).values(lease_expires_at=time.time() + lease_s)
                            .returning(JobRow.id))
            return {str(r[0]) for r in res}

    def update_progress(
        self, job_id: str, stage: str, stage_index: int, done: int, total: int, stage_seconds: dict[str, float],
        owner: str | None = None,
    ) -> bool:
        """Write a running job's progress; False when the job is no longer 'planning' under ``owner``."""
        fence = [] if owner is None else [JobRow.lease_owner == owner]
        with self.session() as s:
            res = s.execute(
                update(JobRow)
                .where(JobRow.id == job_id, JobRow.state == "planning", *fence)
                .values(
                    stage=stage, stage_index=stage_index, done=done, total=total,
                    stage_seconds=stage_seconds, updated_at=time.time(),
                )
            )
            return int(res.rowcount) == 1  # type: ignore[attr-defined]

    def finish_job(
        self, job_id: str, state: str, reason: str | None = None, plan_body: str | None = None,
        stage_seconds: dict[str, float] | None = None, owner: str | None = None,
    ) -> bool:
        """End a job (done / failed / cancelled); stores the plan with 'done'.

        False if it already ended, or (given ``owner``) if that replica's lease was taken over: a
        replica that lost its lease cannot overwrite the run that replaced it.
        """
        assert state in ("done", "failed", "cancelled")
        now = time.time()
        with self.session() as s:
            row = s.get(JobRow, job_id, with_for_update=self._row_locks)
            if row is None or row.state not in ACTIVE_JOB_STATES:
                return False
            if owner is not None and row.lease_owner != owner:
                return False
            row.state, row.reason, row.finished_at, row.updated_at = state, reason, now, now
            row.lease_expires_at = None
            if stage_seconds is not None:
                row.stage_seconds = stage_seconds
            if state == "done" and plan_body is not None:
                plan = s.get(PlanRow, row.mission_id)
                if plan is None:
                    s.add(PlanRow(mission_id=row.mission_id, body=plan_body, created_at=now))
                else:
                    plan.body, plan.created_at = plan_body, now
            self._end_runs(s, [job_id], state, now)
            return True

    @staticmethod
    def _end_runs(s: Session, job_ids: Sequence[str], outcome: str, now: float) -> None:
        s.execute(
            update(JobRunRow).where(JobRunRow.job_id.in_(list(job_ids)), JobRunRow.ended_at.is_(None))
            .values(ended_at=now, outcome=outcome)
        )

    def job_runs(self, job_id: str | None = None) -> list[JobRun]:
        """Every start of ``job_id`` (or of every job), oldest first."""
        q = select(JobRunRow).order_by(JobRunRow.started_at, JobRunRow.id)
        if job_id is not None:
            q = q.where(JobRunRow.job_id == job_id)
        with self.session() as s:
            return [JobRun(r.job_id, r.attempt, r.owner, r.started_at, r.ended_at, r.outcome)
                    for r in s.scalars(q).all()]

    def request_cancel(self, mission_id: str) -> JobRecord | None:
        """Cancel a queued job at once, flag a running one; returns the job as it now is."""
        now = time.time()
        with self.session() as s:
            if s.get(MissionRow, mission_id) is None:
                return None
            row = self._latest_job(s, mission_id)
            if row.state == "queued":
                row.state, row.reason, row.finished_at, row.updated_at = "cancelled", "cancelled by request", now, now
            elif row.state == "planning":
                row.cancel_requested, row.updated_at = True, now
            return _job(row)

    def cancels_requested(self, job_ids: Sequence[str]) -> set[str]:
        """Which of ``job_ids`` have a cancel request."""
        with self.engine.connect() as conn:
            rows = conn.execute(select(JobRow.id).where(JobRow.id.in_(list(job_ids)), JobRow.cancel_requested))
            return {str(r[0]) for r in rows}

    def cancel_requested(self, job_id: str) -> bool:
        with self.session() as s:
            return bool(s.scalar(select(JobRow.cancel_requested).where(JobRow.id == job_id)))

    def requeue(self, job_ids: Sequence[str], owner: str | None = None) -> int:
        """Put running jobs back in the queue without counting the start (a graceful shutdown)."""
        if not job_ids:
            return 0
        fence = [] if owner is None else [JobRow.lease_owner == owner]
        now = time.time()
        with self.session() as s:
            ids = list(s.scalars(
                select(JobRow.id).where(JobRow.id.in_(list(job_ids)), JobRow.state == "planning",
                                        JobRow.cancel_requested.is_(False), *fence)
            ).all())
            if not ids:
                return 0
            res = s.execute(
                update(JobRow)
                .where(JobRow.id.in_(ids), JobRow.state == "planning")
                .values(state="queued", stage=None, stage_index=0, done=0, total=0,
                        attempts=JobRow.attempts - 1, updated_at=now, lease_owner=None, lease_expires_at=None)
            )
            self._end_runs(s, ids, "requeued", now)
            return int(res.rowcount)  # type: ignore[attr-defined]

    def recover_interrupted(self, resume: bool, max_attempts: int) -> tuple[int, int]:
        """On start: take back every job and upload whose holder is gone (see ``reclaim_expired``), and
        those without a holder at all (written by a single-process service before leases, or by tests).

        A holder is gone when its lease expired or when it ran on this host and its process no longer
        exists (``gcs.replica.gone_here``: a service restarted after kill -9 resumes at once).
        Returns (resumed, failed) planning-job counts.
        """
        return self._reclaim(at_start=True, resume=resume, max_attempts=max_attempts)

    def reclaim_expired(self, resume: bool, max_attempts: int) -> tuple[int, int]:
        """Take over work whose lease ran out (its replica died or lost the database).

        A job is re-queued (or, when ``resume`` is off or it was started ``max_attempts`` times, failed
        'interrupted'); an upload is failed 'interrupted' and never resumed (a vehicle may hold a partial
        transfer; re-posting is safe). Returns (resumed, failed) planning-job counts.
        """
        return self._reclaim(at_start=False, resume=resume, max_attempts=max_attempts)

    def _gone(self, s: Session, table: type[JobRow] | type[UploadRow], states: Sequence[str], at_start: bool,
              now: float) -> ColumnElement[bool]:
        from gcs.replica import gone_here

        cond = [table.lease_expires_at < now]
        if at_start:
            owners = s.scalars(
                select(table.lease_owner).where(table.state.in_(list(states)), table.lease_owner.is_not(None))
                .distinct()
            ).all()
            dead = [o for o in owners if o is not None and gone_here(o)]
            cond.append(table.lease_owner.is_(None))
            if dead:
                cond.append(table.lease_owner.in_(dead))
        return or_(*cond)

    def _reclaim(self, at_start: bool, resume: bool, max_attempts: int) -> tuple[int, int]:
        now = time.time()
        resumed = failed = 0
        if not at_start:  # the every-heartbeat sweep: one read, no lock and no write unless a lease ran out
            with self.engine.connect() as conn:
                expired = conn.execute(
                    select(JobRow.id).where(JobRow.state == "planning", JobRow.lease_expires_at < now).limit(1)
                ).first() or conn.execute(
                    select(UploadRow.id).where(UploadRow.state.in_(("queued", "running")),
                                               UploadRow.lease_expires_at < now).limit(1)
                ).first()
            if expired is None:
                return 0, 0
        with self.session() as s:
            q = select(JobRow).where(JobRow.state == "planning", self._gone(s, JobRow, ["planning"], at_start, now))
            if self._row_locks:
                q = q.with_for_update(skip_locked=True)  # two replicas sweeping at once take disjoint rows
            rows = s.scalars(q).all()
            if rows:
                self._end_runs(s, [r.id for r in rows], "lost", now)
            for row in rows:
                if resume and not row.cancel_requested and row.attempts < max_attempts:
                    row.state, row.stage, row.stage_index, row.done, row.total = "queued", None, 0, 0, 0
                    resumed += 1
                else:
                    row.state, row.finished_at = ("cancelled", now) if row.cancel_requested else ("failed", now)
                    row.reason = "cancelled by request" if row.cancel_requested else "interrupted"
                    failed += 1
                row.lease_owner, row.lease_expires_at, row.updated_at = None, None, now
            active = ("queued", "running")
            uq = select(UploadRow).where(UploadRow.state.in_(active), self._gone(s, UploadRow, active, at_start, now))
            if self._row_locks:
                uq = uq.with_for_update(skip_locked=True)
            for up in s.scalars(uq).all():
                up.state, up.reason, up.finished_at, up.updated_at = "failed", "interrupted", now, now
                up.lease_expires_at = None
                vehicles = dict(up.vehicles or {})
                for uid, v in vehicles.items():
                    if v.get("state") not in ("verified", "failed"):
                        vehicles[uid] = {**v, "state": "failed", "error": "interrupted"}
                up.vehicles = vehicles
        return resumed, failed

    # -- plans ---------------------------------------------------------------------------------

    def get_plan(self, mission_id: str) -> str | None:
        with self.session() as s:
            return s.scalar(select(PlanRow.body).where(PlanRow.mission_id == mission_id))

    # -- uploads -------------------------------------------------------------------------------

    def add_upload(
        self, mission_id: str, request: JsonObject, vehicles: Mapping[str, VehicleState], owner: str | None = None,
        lease_s: float | None = None,
    ) -> UploadRecord:
        """Store an upload, held from the start by ``owner`` (the replica that will run it) under a lease."""
        now = time.time()
        row = UploadRow(
            id=new_id(), mission_id=mission_id, state="queued", request=request, vehicles=vehicles,
            created_at=now, updated_at=now, lease_owner=owner,
            lease_expires_at=None if lease_s is None else now + lease_s,
        )
        with self.session() as s:
            s.add(row)
        return _upload(row)

    def get_upload(self, mission_id: str, upload_id: str) -> UploadRecord | None:
        with self.session() as s:
            row = s.get(UploadRow, upload_id)
            return None if row is None or row.mission_id != mission_id else _upload(row)

    def list_uploads(self, mission_id: str) -> list[UploadRecord]:
        with self.session() as s:
            rows = s.scalars(
                select(UploadRow).where(UploadRow.mission_id == mission_id).order_by(UploadRow.created_at)
            ).all()
            return [_upload(r) for r in rows]

    def update_upload(
        self, upload_id: str, state: str | None = None, vehicles: Mapping[str, VehicleState] | None = None,
        reason: str | None = None, owner: str | None = None,
    ) -> bool:
        """Change an upload; False (nothing written) if it is gone or, given ``owner``, held by another."""
        now = time.time()
        with self.session() as s:
            row = s.get(UploadRow, upload_id, with_for_update=self._row_locks)
            if row is None or (owner is not None and row.lease_owner != owner):
                return False
            if owner is not None and row.state in ("done", "failed"):
                return False  # ended, e.g. failed 'interrupted' by a replica that took over an expired lease
            if vehicles is not None:
                row.vehicles = {**(row.vehicles or {}), **vehicles}
            if state is not None:
                assert state in UPLOAD_STATES
                row.state = state
                if state in ("done", "failed"):
                    row.finished_at = now
            if reason is not None:
                row.reason = reason
            row.updated_at = now
            return True

    def renew_upload_leases(self, owner: str, upload_ids: Sequence[str], lease_s: float) -> set[str]:
        """Extend ``owner``'s leases on unfinished uploads; returns the ids it still holds."""
        if not upload_ids:
            return set()
        mine = (UploadRow.id.in_(list(upload_ids)), UploadRow.lease_owner == owner,
                UploadRow.state.in_(("queued", "running")))
        with self.session() as s:
            res = s.execute(update(UploadRow).where(*mine).values(lease_expires_at=time.time() + lease_s)
                            .returning(UploadRow.id))
            return {str(r[0]) for r in res}

    def ping(self) -> bool:
        with self.engine.connect() as conn:
            return conn.execute(text("SELECT 1")).scalar() == 1
