"""Initial schema: missions, jobs (planning), plans, uploads (2026-12-12)."""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from gcs.migrations.columns import floats, optional, owned, required

revision = "0001"
down_revision = None


def _work_of_a_mission() -> list[sa.Column[object]]:
    """The columns a job and an upload start with: their id, the mission they belong to, their state."""
    return [
        sa.Column("id", sa.String(32), primary_key=True),
        owned("missions"),
        sa.Column("state", sa.String(16), nullable=False),
    ]


def upgrade() -> None:
    op.create_table(
        "missions",
        sa.Column("id", sa.String(32), primary_key=True),
        *required(name=sa.String(200)),
        sa.Column("idempotency_key", sa.String(200), nullable=True, unique=True),
        *required(body_hash=sa.String(64), world_key=sa.String(64), body=sa.Text()),
        *floats("created_at"),
    )
    op.create_index("ix_missions_world_key", "missions", ["world_key"])
    op.create_table(
        "jobs",
        *_work_of_a_mission(),
        *optional(stage=sa.String(32)),
        *required(stage_index=sa.Integer(), done=sa.Integer(), total=sa.Integer()),
        *optional(reason=sa.Text()),
        *required(attempts=sa.Integer(), cancel_requested=sa.Boolean(), stage_seconds=sa.JSON()),
        *floats("created_at", "started_at?", "finished_at?", "updated_at"),
    )
    op.create_index("ix_jobs_mission_id", "jobs", ["mission_id"])
    op.create_index("ix_jobs_state", "jobs", ["state"])
    op.create_table(
        "plans",
        sa.Column("mission_id", sa.String(32), sa.ForeignKey("missions.id", ondelete="CASCADE"), primary_key=True),
        *required(body=sa.Text()),
        *floats("created_at"),
    )
    op.create_table(
        "uploads",
        *_work_of_a_mission(),
        *required(request=sa.JSON(), vehicles=sa.JSON()),
        *optional(reason=sa.Text()),
        *floats("created_at", "finished_at?", "updated_at"),
    )
    op.create_index("ix_uploads_mission_id", "uploads", ["mission_id"])
    op.create_index("ix_uploads_state", "uploads", ["state"])


def downgrade() -> None:
    for table in ("uploads", "plans", "jobs", "missions"):  # children first
        op.drop_table(table)
