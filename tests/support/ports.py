"""Free loopback TCP ports for the servers a test starts (replicas, Dask clusters)."""

from __future__ import annotations

import random
import socket


def free_loopback_ports(n: int, lo: int = 30000, hi: int = 30999) -> list[int]:
    """``n`` distinct loopback ports in [lo, hi] that nothing held when they were picked."""
    found: list[int] = []
    for _ in range(200 * n):
        port = random.randint(lo, hi)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        if port not in found:
            found.append(port)
        if len(found) == n:
            return found
    raise RuntimeError(f"no {n} free ports in {lo}-{hi}")
