"""The one progress protocol of long work: ``progress(stage, done, total)``.

The CLI shows it as a progress bar, the service as job progress. Planner code calls it often and
cheaply; a listener that wants fewer updates throttles on its side.
"""

from __future__ import annotations

from typing import Protocol


class Progress(Protocol):
    """Called with a stage name ("stage1", "stage2", ...), units done and units in all."""

    def __call__(self, stage: str, done: int, total: int) -> None: ...


def no_progress(stage: str, done: int, total: int) -> None:
    """The listener used when nobody listens."""


class Cancelled(Exception):
    """Raised from a progress callback to stop planning cleanly (a job was cancelled)."""
