"""Fault injection for one mock vehicle's link: loss, duplication, reordering, delay / jitter.

``FaultyPort`` wraps the vehicle's byte port, chunk by chunk (a UDP datagram or one queued frame is one
MAVLink frame), in both directions, so the GCS sees what a bad radio link does to whole frames. The
vehicle-level faults (a drop of the connection mid-transfer, a reboot, NACKs on chosen items, a small
item limit, refused or swallowed parameters, a stall) are read by the mock vehicle itself from the same
``Faults`` value. For a real SITL the same link faults come from the datagram proxy
``sitl_mocks.udp_proxy``.
"""

from __future__ import annotations

import heapq
import itertools
import random
import threading
import time
from dataclasses import dataclass, field

from sitl_mocks.wire import Port


@dataclass
class Faults:
    """What goes wrong on one link (all off by default). Probabilities are 0..1 per message."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: float = 0.0  # seconds added to every message
    jitter: float = 0.0  # extra uniform 0..jitter seconds
    drop_at_item: int | None = None  # go silent when this upload item arrives ...
    drop_for: float = 2.0  # ... for this many wall seconds (the connection drop)
    reboot_at_item: int | None = None  # reboot when this upload item arrives (once)
    nack_items: dict[int, int] = field(default_factory=dict)  # upload seq -> MAV_MISSION_RESULT code
    item_limit: int | None = None  # refuse larger plans with NO_SPACE
    param_refuse: frozenset[str] = frozenset()  # parameters whose PARAM_SET is answered with the old value
    param_value_drop: int = 0  # swallow this many PARAM_VALUE answers (then answer normally)
    stall_at_item: int | None = None  # stop answering (but keep the link) when this upload item arrives ...
    stall_for: float = 2.0  # ... for this many wall seconds, then carry on where it was
    seed: int = 0

    def __post_init__(self) -> None:
        check_link_faults(self, "faults.", {"delay": self.delay, "jitter": self.jitter})

    @property
    def link_faults(self) -> bool:
        return bool(self.loss or self.duplicate or self.reorder or self.delay or self.jitter)


def check_link_faults(faults: object, prefix: str, seconds: dict[str, float]) -> None:
    """ValueError naming the field: loss / duplicate / reorder are probabilities, ``seconds`` not negative."""
    for name in ("loss", "duplicate", "reorder"):
        value = getattr(faults, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{prefix}{name} must be a probability 0..1, got {value}")
    bad = [f"{prefix}{k}" for k, v in seconds.items() if v < 0]
    if bad:
        raise ValueError(f"{' and '.join(bad)} must be >= 0 seconds")


class FaultyPort:
    """A port that loses, duplicates, reorders and delays chunks in both directions."""

    def __init__(self, inner: Port, faults: Faults) -> None:
        self.inner = inner
        self.faults = faults
        self._rng = random.Random(faults.seed)
        self._lock = threading.Lock()
        self._outgoing: list[tuple[float, int, bytes]] = []  # (due, tie, msg) heap
        self._incoming: list[tuple[float, int, bytes]] = []
        self._held_out: bytes | None = None
        self._held_in: bytes | None = None
        self._tie = itertools.count()
        self.silent_until = 0.0  # a dropped connection: nothing in or out until then

    def _delay(self) -> float:
        f = self.faults
        return f.delay + (self._rng.uniform(0.0, f.jitter) if f.jitter else 0.0)

    def _schedule(self, heap: list[tuple[float, int, bytes]], msg: bytes, now: float) -> None:
        """Apply loss, duplication and reordering to one message and queue what survives."""
        f = self.faults
        if self._rng.random() < f.loss:
            return
        copies = 2 if self._rng.random() < f.duplicate else 1
        for _ in range(copies):
            heapq.heappush(heap, (now + self._delay(), next(self._tie), msg))

    def _reordered(self, msg: bytes, outgoing: bool) -> list[bytes]:
        """With probability ``reorder`` hold this message back until the next one has gone."""
        held = self._held_out if outgoing else self._held_in
        if held is not None:
            if outgoing:
                self._held_out = None
            else:
                self._held_in = None
            return [msg, held]
        if self._rng.random() < self.faults.reorder:
            if outgoing:
                self._held_out = msg
            else:
                self._held_in = msg
            return []
        return [msg]

    def _flush(self, now: float) -> None:
        while self._outgoing and self._outgoing[0][0] <= now:
            _, _, msg = heapq.heappop(self._outgoing)
            self.inner.write(msg)

    def _admit(self, msg: bytes, outgoing: bool) -> float:
        """Queue a chunk in its direction (unless the link is silent now); the time it was taken at."""
        now = time.monotonic()
        if now >= self.silent_until:
            queue = self._outgoing if outgoing else self._incoming
            for m in self._reordered(msg, outgoing=outgoing):
                self._schedule(queue, m, now)
        return now

    def write(self, msg: bytes) -> None:
        with self._lock:
            self._flush(self._admit(msg, outgoing=True))

    def read(self, timeout: float) -> bytes | None:
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                now = time.monotonic()
                self._flush(now)
                if self._incoming and self._incoming[0][0] <= now:
                    return heapq.heappop(self._incoming)[2]
            remaining = deadline - time.monotonic()
            msg = self.inner.read(max(0.0, min(remaining, 0.005)))
            if msg is None:
                if remaining <= 0:
                    return None
                continue
            with self._lock:
                self._admit(msg, outgoing=False)

    def close(self) -> None:
        self.inner.close()
