"""Persistence of missions, plans, planning jobs and uploads (SQLAlchemy 2; SQLite or PostgreSQL).

The database is the source of truth for every state the API shows: the job runner reads queued work
from it and writes progress to it, so a restart finds everything that was accepted.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    bindparam,
    create_engine,
    event,
    func,
    select,
    text,
    update,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, aliased, mapped_column, sessionmaker

JOB_STATES = ("queued", "planning", "done", "failed", "cancelled")
UPLOAD_STATES = ("queued", "running", "done", "failed")
ACTIVE_JOB_STATES = ("queued", "planning")


class Base(DeclarativeBase):
    pass


class MissionRow(Base):
    __tablename__ = "missions"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    idempotency_key: Mapped[str | None] = mapped_column(String(200), unique=True, nullable=True)
    body_hash: Mapped[str] = mapped_column(String(64))
    world_key: Mapped[str] = mapped_column(String(64), index=True)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[float] = mapped_column(Float)


class JobRow(Base):
    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    state: Mapped[str] = mapped_column(String(16), index=True)
    stage: Mapped[str | None] = mapped_column(String(32), nullable=True)
    stage_index: Mapped[int] = mapped_column(Integer, default=0)
    done: Mapped[int] = mapped_column(Integer, default=0)
    total: Mapped[int] = mapped_column(Integer, default=0)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    stage_seconds: Mapped[dict[str, float]] = mapped_column(JSON, default=dict)
    created_at: Mapped[float] = mapped_column(Float)
    started_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    finished_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    updated_at: Mapped[float] = mapped_column(Float)


class PlanRow(Base):
    __tablename__ = "plans"

    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), primary_key=True)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[float] = mapped_column(Float)


class UploadRow(Base):
    __tablename__ = "uploads"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    state: Mapped[str] = mapped_column(String(16), index=True)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    vehicles: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[float] = mapped_column(Float)
    finished_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    updated_at: Mapped[float] = mapped_column(Float)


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


@dataclass(frozen=True)
class JobRecord:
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
class UploadRecord:
    id: str
    mission_id: str
    state: str
    request: dict[str, Any]
    vehicles: dict[str, Any]
    reason: str | None
    created_at: float
    finished_at: float | None
    updated_at: float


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


def _summary_and_job(r: Any) -> tuple[MissionSummary, JobRecord]:
    """A row of _SUMMARY_SELECT: four mission columns, then every jobs column in table order."""
    m = MissionSummary(r[0], r[1], r[2], r[3])
    j = dict(zip((c.name for c in _JOB_COLUMNS), r[4:], strict=True))
    return m, JobRecord(
        j["id"], j["mission_id"], j["state"], j["stage"], j["stage_index"], j["done"], j["total"], j["reason"],
        j["attempts"], bool(j["cancel_requested"]), dict(j["stage_seconds"] or {}), j["created_at"],
        j["started_at"], j["finished_at"], j["updated_at"],
    )


class IdempotencyConflict(Exception):
    """The Idempotency-Key was used before with a different mission body."""


def _job(r: JobRow) -> JobRecord:
    return JobRecord(
        r.id, r.mission_id, r.state, r.stage, r.stage_index, r.done, r.total, r.reason, r.attempts,
        r.cancel_requested, dict(r.stage_seconds or {}), r.created_at, r.started_at, r.finished_at,
        r.updated_at,
    )


def _upload(r: UploadRow) -> UploadRecord:
    return UploadRecord(
        r.id, r.mission_id, r.state, dict(r.request), dict(r.vehicles or {}), r.reason, r.created_at,
        r.finished_at, r.updated_at,
    )


def _mission(r: MissionRow) -> MissionRecord:
    return MissionRecord(r.id, r.name, r.idempotency_key, r.created_at, r.body)


def world_key(mission: dict[str, Any]) -> str:
    """Missions over the same world (bounds, margin, obstacles) share stage-1 paths."""
    world = {k: mission.get(k) for k in ("bounds", "safety_margin", "obstacles")}
    return hashlib.sha256(json.dumps(world, sort_keys=True).encode()).hexdigest()


def _canonical(body: dict[str, Any]) -> tuple[str, str]:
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
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        return engine
    connect_args: dict[str, Any] = {}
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
        self._write_lock: contextlib.AbstractContextManager[Any] = (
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
            if self.schema and conn.dialect.name == "postgresql":
                conn.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{self.schema}"'))
                conn.execute(text(f'SET search_path TO "{self.schema}"'))
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")

    def close(self) -> None:
        self.engine.dispose()

    # -- missions ---------------------------------------------------------------------------

    def add_mission(
        self, body: dict[str, Any], name: str, idempotency_key: str | None = None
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

    def find_idempotent(self, key: str, body: dict[str, Any]) -> tuple[MissionRecord, JobRecord] | None:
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

    def claim_next_job(self) -> JobRecord | None:
        """Move the oldest queued job to 'planning' (attempts + 1) and return it."""
        with self.session() as s:
            row = s.scalars(
                select(JobRow).where(JobRow.state == "queued").order_by(JobRow.created_at, JobRow.id).limit(1)
            ).first()
            if row is None:
                return None
            now = time.time()
            claimed = s.execute(
                update(JobRow)
                .where(JobRow.id == row.id, JobRow.state == "queued")
                .values(state="planning", attempts=JobRow.attempts + 1, started_at=now, updated_at=now)
            )
            if claimed.rowcount != 1:  # type: ignore[attr-defined]
                return None
            s.refresh(row)
            return _job(row)

    def update_progress(
        self, job_id: str, stage: str, stage_index: int, done: int, total: int, stage_seconds: dict[str, float]
    ) -> None:
        with self.session() as s:
            s.execute(
                update(JobRow)
                .where(JobRow.id == job_id, JobRow.state == "planning")
                .values(
                    stage=stage, stage_index=stage_index, done=done, total=total,
                    stage_seconds=stage_seconds, updated_at=time.time(),
                )
            )

    def finish_job(
        self, job_id: str, state: str, reason: str | None = None, plan_body: str | None = None,
        stage_seconds: dict[str, float] | None = None,
    ) -> bool:
        """End a job (done / failed / cancelled); stores the plan with 'done'. False if already ended."""
        assert state in ("done", "failed", "cancelled")
        now = time.time()
        with self.session() as s:
            row = s.get(JobRow, job_id)
            if row is None or row.state not in ACTIVE_JOB_STATES:
                return False
            row.state, row.reason, row.finished_at, row.updated_at = state, reason, now, now
            if stage_seconds is not None:
                row.stage_seconds = stage_seconds
            if state == "done" and plan_body is not None:
                plan = s.get(PlanRow, row.mission_id)
                if plan is None:
                    s.add(PlanRow(mission_id=row.mission_id, body=plan_body, created_at=now))
                else:
                    plan.body, plan.created_at = plan_body, now
            return True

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

    def cancel_requested(self, job_id: str) -> bool:
        with self.session() as s:
            return bool(s.scalar(select(JobRow.cancel_requested).where(JobRow.id == job_id)))

    def requeue(self, job_ids: Sequence[str]) -> int:
        """Put running jobs back in the queue without counting the start (a graceful shutdown)."""
        if not job_ids:
            return 0
        with self.session() as s:
            res = s.execute(
                update(JobRow)
                .where(JobRow.id.in_(list(job_ids)), JobRow.state == "planning", JobRow.cancel_requested.is_(False))
                .values(state="queued", stage=None, stage_index=0, done=0, total=0,
                        attempts=JobRow.attempts - 1, updated_at=time.time())
            )
            return int(res.rowcount)  # type: ignore[attr-defined]

    def recover_interrupted(self, resume: bool, max_attempts: int) -> tuple[int, int]:
        """After a crash: re-queue (or fail 'interrupted') every job left 'planning'; fail running uploads.

        Returns (resumed, failed) planning-job counts.
        """
        now = time.time()
        resumed = failed = 0
        with self.session() as s:
            for row in s.scalars(select(JobRow).where(JobRow.state == "planning")).all():
                if resume and not row.cancel_requested and row.attempts < max_attempts:
                    row.state, row.stage, row.stage_index, row.done, row.total = "queued", None, 0, 0, 0
                    resumed += 1
                else:
                    row.state, row.finished_at = ("cancelled", now) if row.cancel_requested else ("failed", now)
                    row.reason = "cancelled by request" if row.cancel_requested else "interrupted"
                    failed += 1
                row.updated_at = now
            for up in s.scalars(select(UploadRow).where(UploadRow.state.in_(("queued", "running")))).all():
                up.state, up.reason, up.finished_at, up.updated_at = "failed", "interrupted", now, now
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

    def add_upload(self, mission_id: str, request: dict[str, Any], vehicles: dict[str, Any]) -> UploadRecord:
        now = time.time()
        row = UploadRow(
            id=new_id(), mission_id=mission_id, state="queued", request=request, vehicles=vehicles,
            created_at=now, updated_at=now,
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
        self, upload_id: str, state: str | None = None, vehicles: dict[str, Any] | None = None,
        reason: str | None = None,
    ) -> None:
        now = time.time()
        with self.session() as s:
            row = s.get(UploadRow, upload_id)
            if row is None:
                return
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

    def ping(self) -> bool:
        with self.engine.connect() as conn:
            return conn.execute(text("SELECT 1")).scalar() == 1
