"""The executor seam: where stage-1 work fans out, a process pool here, a Dask cluster elsewhere.

Planner code calls ``executor.map(fn, chunks)`` and never knows which is behind it. ``fn`` must be a
picklable top-level function; results come back in input order.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """A map that may run elsewhere; results are yielded in input order as they complete."""

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]: ...


class SerialExecutor:
    """Runs in this process: for tests, tiny jobs and debugging."""

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        return (fn(x) for x in items)


class ProcessPool:
    """A local process pool (default); ``workers=0`` means one per core."""

    def __init__(self, workers: int = 0) -> None:
        self.workers = workers or os.cpu_count() or 1

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        work = list(items)
        if self.workers == 1 or len(work) <= 1:
            yield from (fn(x) for x in work)
            return
        with ProcessPoolExecutor(max_workers=self.workers) as pool:
            yield from pool.map(fn, work)


class DaskExecutor:
    """A Dask distributed cluster named by its scheduler address (``tcp://HOST:PORT``)."""

    def __init__(self, address: str) -> None:
        from distributed import Client

        self.client = Client(address)  # type: ignore[no-untyped-call]

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        from distributed import as_completed

        futures = self.client.map(fn, list(items), pure=False)
        done: dict[int, R] = {}
        order = {f.key: i for i, f in enumerate(futures)}
        nxt = 0
        for fut in as_completed(futures):  # type: ignore[no-untyped-call]
            done[order[fut.key]] = fut.result()
            while nxt in done:
                yield done.pop(nxt)
                nxt += 1


def make_executor(workers: int = 0, dask_address: str | None = None) -> Executor:
    """The executor the settings ask for."""
    if dask_address:
        return DaskExecutor(dask_address)
    if workers == 1:
        return SerialExecutor()
    return ProcessPool(workers)
