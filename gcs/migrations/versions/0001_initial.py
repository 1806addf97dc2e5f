"""Initial schema: missions, jobs (planning), plans, uploads.

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def _work_of_a_mission() -> list[sa.Column[object]]:
    """The columns a job and an upload start with: their id, the mission they belong to, their state."""
    return [
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("mission_id", sa.String(32), sa.ForeignKey("missions.id", ondelete="CASCADE"), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
    ]


def _times(*names: str) -> list[sa.Column[object]]:
    """Timestamp columns (seconds since the epoch); ``?`` after a name: it may be null."""
    return [sa.Column(n.rstrip("?"), sa.Float(), nullable=n.endswith("?")) for n in names]


def upgrade() -> None:
    op.create_table(
        "missions",
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("idempotency_key", sa.String(200), nullable=True, unique=True),
        sa.Column("body_hash", sa.String(64), nullable=False),
        sa.Column("world_key", sa.String(64), nullable=False),
        sa.Column("body", sa.Text(), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
    )
    op.create_index("ix_missions_world_key", "missions", ["world_key"])
    op.create_table(
        "jobs",
        *_work_of_a_mission(),
        sa.Column("stage", sa.String(32), nullable=True),
        sa.Column("stage_index", sa.Integer(), nullable=False),
        sa.Column("done", sa.Integer(), nullable=False),
        sa.Column("total", sa.Integer(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("cancel_requested", sa.Boolean(), nullable=False),
        sa.Column("stage_seconds", sa.JSON(), nullable=False),
        *_times("created_at", "started_at?", "finished_at?", "updated_at"),
    )
    op.create_index("ix_jobs_mission_id", "jobs", ["mission_id"])
    op.create_index("ix_jobs_state", "jobs", ["state"])
    op.create_table(
        "plans",
        sa.Column("mission_id", sa.String(32), sa.ForeignKey("missions.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("body", sa.Text(), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
    )
    op.create_table(
        "uploads",
        *_work_of_a_mission(),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("vehicles", sa.JSON(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        *_times("created_at", "finished_at?", "updated_at"),
    )
    op.create_index("ix_uploads_mission_id", "uploads", ["mission_id"])
    op.create_index("ix_uploads_state", "uploads", ["state"])


def downgrade() -> None:
    op.drop_table("uploads")
    op.drop_table("plans")
    op.drop_table("jobs")
    op.drop_table("missions")
