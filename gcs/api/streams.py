"""Server-sent event streams: one shared status reader for all of them, and a cap on streams per client.

Each stream used to poll the database on its own (a thread hop and a query every 0.2 s per stream),
so 200 open streams meant 1,000 hops a second competing with every other request for the event
loop and the thread pool. Now one reader, in a thread of its own, reads every *watched mission* in one
query per tick and wakes the streams of the missions that changed; a stream only sends what it is given.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from gcs.api.errors import ApiError

log = logging.getLogger("gcs.api")


@dataclass(frozen=True)
class Snapshot:
    """A mission's status as sent: its MissionStatus JSON, and whether the plan has ended."""

    text: str
    terminal: bool


@dataclass
class _Watch:
    subscribers: int = 0
    snapshot: Snapshot | None = None
    version: int = 0  # 0: not read yet
    changed: asyncio.Event = field(default_factory=asyncio.Event)


class StatusFeed:
    """Reads the status of every mission some stream watches, once per ``interval``, off the event loop.

    ``read(ids)`` returns the snapshots of the missions that exist (one query for all of them).
    """

    def __init__(self, read: Callable[[list[str]], dict[str, Snapshot]], interval: float = 0.2) -> None:
        self._read = read
        self.interval = interval
        self._watches: dict[str, _Watch] = {}
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="status-feed")
        self._task: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None

    async def follow(self, mission_id: str, seconds: float) -> AsyncIterator[Snapshot]:
        """Each new status of the mission, until its plan ends, the mission is gone or ``seconds`` pass."""
        loop = asyncio.get_running_loop()
        watch = self._watches.setdefault(mission_id, _Watch())
        watch.subscribers += 1
        self._ensure_reader()
        deadline = loop.time() + seconds
        seen = 0
        try:
            while True:
                if watch.version != seen:
                    seen = watch.version
                    if watch.snapshot is None:
                        return
                    yield watch.snapshot
                    if watch.snapshot.terminal:
                        return
                    continue  # it may have changed again while the event was sent
                remaining = deadline - loop.time()
                if remaining <= 0:
                    return
                try:
                    await asyncio.wait_for(watch.changed.wait(), remaining)
                except TimeoutError:
                    return
        finally:
            watch.subscribers -= 1
            if watch.subscribers == 0 and self._watches.get(mission_id) is watch:
                del self._watches[mission_id]

    def watched(self) -> int:
        return len(self._watches)

    def _ensure_reader(self) -> None:
        if self._task is None or self._task.done():
            self._wake = asyncio.Event()
            self._task = asyncio.get_running_loop().create_task(self._run(), name="status-feed")
        assert self._wake is not None
        self._wake.set()  # a new watch is read at once, not at the next tick

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        assert self._wake is not None
        wake = self._wake
        next_tick = loop.time()
        while self._watches:
            wake.clear()
            now = loop.time()
            if now >= next_tick:
                ids = list(self._watches)
                next_tick = now + self.interval
            else:
                ids = [m for m, w in self._watches.items() if w.version == 0]
            if ids:
                try:
                    read = await loop.run_in_executor(self._executor, self._read_all, ids)
                except Exception:  # a database hiccup: try again at the next tick
                    log.exception("status feed read failed")
                    read = {}
                for mission_id, snapshot in read.items():
                    watch = self._watches.get(mission_id)
                    if watch is not None and (watch.version == 0 or snapshot != watch.snapshot):
                        watch.snapshot, watch.version = snapshot, watch.version + 1
                        changed, watch.changed = watch.changed, asyncio.Event()
                        changed.set()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(wake.wait(), max(0.0, next_tick - loop.time()))

    def _read_all(self, ids: list[str]) -> dict[str, Snapshot | None]:
        found = self._read(ids)
        return {mission_id: found.get(mission_id) for mission_id in ids}  # absent: the mission is gone

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        self._executor.shutdown(wait=False, cancel_futures=True)


class StreamSlot:
    """One open stream of one client; released once (idempotent)."""

    def __init__(self, slots: StreamSlots, client: str) -> None:
        self._slots, self._client, self._held = slots, client, True

    def release(self) -> None:
        if self._held:
            self._held = False
            self._slots._release(self._client)


class StreamSlots:
    """At most ``limit`` open event streams per client (its API key, else its address): 429 beyond."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._open: dict[str, int] = {}
        self._lock = threading.Lock()

    def acquire(self, client: str) -> StreamSlot:
        with self._lock:
            n = self._open.get(client, 0)
            if n >= self.limit:
                raise ApiError(429, "too_many_streams", f"this client has {n} event streams open; the limit is "
                               f"{self.limit} (max_streams_per_client)", headers={"Retry-After": "5"})
            self._open[client] = n + 1
        return StreamSlot(self, client)

    def _release(self, client: str) -> None:
        with self._lock:
            n = self._open.get(client, 0) - 1
            if n > 0:
                self._open[client] = n
            else:
                self._open.pop(client, None)

    def open(self, client: str) -> int:
        with self._lock:
            return self._open.get(client, 0)
