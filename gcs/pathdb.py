"""The on-disk path database: stage-1 paths in one SQLite file, reused by every run over the same world.

Implements ``planner.paths.pathdb.PathStore``. Keys already encode world, geometry class, settings and
endpoints, so the table is a plain key -> (waypoints, reason, cached travel times) map; waypoints are
little-endian float64 triples in a BLOB, times float64 (forward, backward) pairs, one per motion class
named in ``motions`` ('|'-separated). It is a ``LegStore`` too: stage 3's smoothed legs in a second table,
key -> ``planner.smoothing.stored.encode_leg`` bytes. WAL mode and a busy timeout let several planning
processes share one database.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import platformdirs

from planner.paths.pathdb import StoredPath
from planner.smoothing.stored import decode_leg, encode_leg
from planner.smoothing.types import SmoothedLeg

APP_NAME = "uav-mission-planner"
FILE_NAME = "paths.sqlite3"
TABLE = "paths_v2"  # v1 had no cached times; its rows are simply not read
LEG_TABLE = "legs_v1"  # keys name the leg format (planner.smoothing.stored.LEG_FORMAT)
_BATCH = 900  # SQLite's default limit on bound parameters is 999


def default_directory() -> Path:
    """Where the path database lives unless ``--path-db`` says otherwise (the user's data directory)."""
    return platformdirs.user_data_path(APP_NAME) / "pathdb"


class SqlitePathStore:
    """A PathStore in ``DIRECTORY/paths.sqlite3`` (created on first use)."""

    def __init__(self, directory: Path | str | None = None) -> None:
        self.directory = Path(directory) if directory is not None else default_directory()
        self.directory.mkdir(parents=True, exist_ok=True)
        self.file = self.directory / FILE_NAME
        # One connection per store, usable from any thread of the service (calls are serialised).
        self._db = sqlite3.connect(self.file, timeout=60.0, check_same_thread=False)
        self._lock = threading.Lock()
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute(
            f"CREATE TABLE IF NOT EXISTS {TABLE} (key TEXT PRIMARY KEY, waypoints BLOB, reason TEXT, motions TEXT,"
            " times BLOB) WITHOUT ROWID"
        )
        self._db.execute(f"CREATE TABLE IF NOT EXISTS {LEG_TABLE} (key TEXT PRIMARY KEY, leg BLOB) WITHOUT ROWID")
        self._db.commit()

    def get_many(self, keys: Sequence[str]) -> dict[str, StoredPath]:
        with self._lock:
            return self._get_many(keys)

    def _get_many(self, keys: Sequence[str]) -> dict[str, StoredPath]:
        out: dict[str, StoredPath] = {}
        for s in range(0, len(keys), _BATCH):
            part = list(keys[s : s + _BATCH])
            marks = ",".join("?" * len(part))
            rows = self._db.execute(
                f"SELECT key, waypoints, reason, motions, times FROM {TABLE} WHERE key IN ({marks})", part
            )
            for key, blob, reason, motions, times in rows:
                line = None if blob is None else np.frombuffer(blob, dtype="<f8").reshape(-1, 3).copy()
                tau = None if times is None else np.frombuffer(times, dtype="<f8").reshape(-1, 2)
                out[key] = StoredPath(line, reason, tuple(motions.split("|")) if motions else (), tau)
        return out

    def put_many(self, items: Mapping[str, StoredPath]) -> None:
        rows = [
            (
                key,
                None if sp.waypoints is None else np.ascontiguousarray(sp.waypoints, dtype="<f8").tobytes(),
                sp.reason,
                "|".join(sp.motions) if sp.motions else None,
                None if sp.times is None else np.ascontiguousarray(sp.times, dtype="<f8").tobytes(),
            )
            for key, sp in items.items()
        ]
        with self._lock, self._db:
            self._db.executemany(
                f"INSERT OR REPLACE INTO {TABLE} (key, waypoints, reason, motions, times) VALUES (?, ?, ?, ?, ?)",
                rows,
            )

    def get_legs(self, keys: Sequence[str]) -> dict[str, SmoothedLeg]:
        out: dict[str, SmoothedLeg] = {}
        with self._lock:
            for s in range(0, len(keys), _BATCH):
                part = list(keys[s : s + _BATCH])
                marks = ",".join("?" * len(part))
                for key, blob in self._db.execute(f"SELECT key, leg FROM {LEG_TABLE} WHERE key IN ({marks})", part):
                    out[key] = decode_leg(blob)
        return out

    def put_legs(self, items: Mapping[str, SmoothedLeg]) -> None:
        rows = [(key, encode_leg(leg)) for key, leg in items.items()]
        with self._lock, self._db:
            self._db.executemany(f"INSERT OR REPLACE INTO {LEG_TABLE} (key, leg) VALUES (?, ?)", rows)

    def __len__(self) -> int:
        (count,) = self._db.execute(f"SELECT COUNT(*) FROM {TABLE}").fetchone()
        return int(count)

    def close(self) -> None:
        self._db.close()


PathStore = SqlitePathStore
"""The name the service uses for the on-disk store."""


def open_path_store(directory: Path | str) -> SqlitePathStore:
    """The path database in ``directory`` (``default_directory()`` is the user's; a caller with none has none)."""
    return SqlitePathStore(directory)
