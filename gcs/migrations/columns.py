"""The column groups the revisions repeat, as functions of their names.

Revisions import these, so what a helper returns is frozen: never change one (a revision would then
create another schema than it did); add a new helper instead.
"""

from __future__ import annotations

import sqlalchemy as sa

ColumnType = sa.String | sa.JSON | sa.Integer | sa.Boolean  # the types the revisions use (Text is a String)


def floats(*names: str) -> list[sa.Column[object]]:
    """Float columns (seconds since the epoch, metres, degrees); ``?`` after a name: it may be null."""
    return [sa.Column(n.rstrip("?"), sa.Float(), nullable=n.endswith("?")) for n in names]


def owned(parent: str, key: str = "id") -> sa.Column[object]:
    """The not-null column ``<parent minus s>_<key>`` naming a row of ``parent``, deleted with it."""
    name = f"{parent.removesuffix('s')}_{key}"
    return sa.Column(name, sa.String(32), sa.ForeignKey(f"{parent}.{key}", ondelete="CASCADE"), nullable=False)


def log_of(parent: str) -> list[sa.Column[object]]:
    """A log table's first columns: its own counter and the ``parent`` row an entry belongs to."""
    return [sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True), owned(parent)]


def leased() -> list[sa.Column[object]]:
    """Who holds a row's work and until when (several replicas on one database)."""
    return [sa.Column("lease_owner", sa.String(160), nullable=True), *floats("lease_expires_at?")]


def required(**types: ColumnType) -> list[sa.Column[object]]:
    """Not-null columns, by name and type, in the order given."""
    return [sa.Column(name, t, nullable=False) for name, t in types.items()]


def optional(**types: ColumnType) -> list[sa.Column[object]]:
    """Nullable columns, by name and type, in the order given."""
    return [sa.Column(name, t, nullable=True) for name, t in types.items()]
