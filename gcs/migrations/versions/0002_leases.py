"""Leases for several replicas on one database: an owner and an expiry on jobs and uploads, and a log of
every start of a planning job (``job_runs``: who ran which attempt and how it ended) (2026-12-17)."""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from gcs.migrations.columns import floats, leased, log_of, optional, required

revision = "0002"
down_revision = "0001"


def upgrade() -> None:
    for table in ("jobs", "uploads"):
        for column in leased():
            op.add_column(table, column)
    op.create_index("ix_jobs_state_created_at", "jobs", ["state", "created_at"])
    op.create_table(
        "job_runs",
        *log_of("jobs"),
        *required(attempt=sa.Integer()),
        *optional(owner=sa.String(160)),
        *floats("started_at", "ended_at?"),
        *optional(outcome=sa.String(16)),
    )
    op.create_index("ix_job_runs_job_id", "job_runs", ["job_id"])


def downgrade() -> None:
    op.drop_table("job_runs")
    op.drop_index("ix_jobs_state_created_at", "jobs")
    for table in ("uploads", "jobs"):
        with op.batch_alter_table(table) as batch:
            batch.drop_column("lease_expires_at")
            batch.drop_column("lease_owner")
