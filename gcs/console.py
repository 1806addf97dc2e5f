"""Terminal progress for long work: the Progress protocol drawn as rich progress bars."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from planner.progress import Progress as ProgressCallback
from planner.progress import no_progress

STAGE_NAMES = {
    "stage1": "stage 1  pairwise paths",
    "stage2": "stage 2  routes",
    "stage3": "stage 3  smoothing",
}


@contextmanager
def progress_bar(enabled: bool | None = None) -> Iterator[ProgressCallback]:
    """A progress callback drawing one bar per stage on a terminal (silent when not a TTY)."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        yield no_progress
        return
    bars: dict[str, TaskID] = {}
    with Progress(
        TextColumn("{task.description:<26}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=False,
    ) as view:

        def update(stage: str, done: int, total: int) -> None:
            if stage not in bars:
                bars[stage] = view.add_task(STAGE_NAMES.get(stage, stage), total=max(total, 1))
            view.update(bars[stage], completed=done, total=max(total, 1))

        yield update
