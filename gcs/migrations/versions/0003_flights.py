"""Flight operations: flights (state machine, per-vehicle progress, lease), flown samples, events, and
vehicles registered through the API (2026-12-17)."""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from gcs.migrations.columns import floats, leased, log_of, optional, owned, required

revision = "0003"
down_revision = "0002"


def upgrade() -> None:
    op.create_table(
        "registered_vehicles",
        sa.Column("name", sa.String(64), primary_key=True),
        *required(spec=sa.JSON()),
        *floats("created_at"),
    )
    op.create_table(
        "flights",
        sa.Column("id", sa.String(32), primary_key=True),
        owned("missions"),
        *required(mode=sa.String(16), state=sa.String(16), request=sa.JSON(), vehicles=sa.JSON()),
        *floats("t0?", "time_scale"),
        *optional(reason=sa.Text(), report=sa.JSON(), plan=sa.Text()),
        *floats("created_at", "updated_at", "finished_at?"),
        *leased(),
    )
    op.create_index("ix_flights_mission_id", "flights", ["mission_id"])
    op.create_index("ix_flights_state", "flights", ["state"])
    op.create_table(
        "flight_samples",
        *log_of("flights"),
        *required(uav=sa.String(64)),
        *floats("t", "lat", "lon", "alt", "x", "y", "z"),
        *optional(mode=sa.String(32), armed=sa.Boolean()),
    )
    op.create_index("ix_flight_samples_flight_id", "flight_samples", ["flight_id"])
    op.create_table(
        "flight_events",
        *log_of("flights"),
        *floats("at"),
        *optional(uav=sa.String(64)),
        *required(kind=sa.String(32), message=sa.Text()),
    )
    op.create_index("ix_flight_events_flight_id", "flight_events", ["flight_id"])


def downgrade() -> None:
    for table in ("flight_events", "flight_samples", "flights", "registered_vehicles"):  # children first
        op.drop_table(table)
