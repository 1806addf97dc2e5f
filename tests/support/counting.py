"""Counting what the planner computes, for tests that check that a store spares the work."""

from __future__ import annotations

import pytest

from planner.settings import SmoothingSettings
from planner.smoothing import batch
from planner.smoothing.types import LegProblem, SmoothedLeg


def counting_smoother(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Count the legs handed to the smoother (``batch.smooth_legs``) from here on: one entry per call."""
    calls: list[int] = []
    real = batch.smooth_legs

    def counted(problems: tuple[LegProblem, ...], method: str, settings: SmoothingSettings) -> list[SmoothedLeg]:
        calls.append(len(problems))
        return real(problems, method, settings)

    monkeypatch.setattr(batch, "smooth_legs", counted)
    return calls
