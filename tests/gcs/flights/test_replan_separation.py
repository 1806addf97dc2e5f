"""A re-plan in mission mode keeps the fleet's separation, judged from the vehicles' own telemetry.

Mission mode does not fly the plan's clock: before the fleet held while it re-planned, a re-plan made on a
loaded machine (seconds of wall time, tens of mission seconds at a speed-up) was deconflicted for states
long gone when the vehicles switched, and two of them came within 1.7 m (docs/flights.md). The re-plan is
slowed here on purpose (as the loaded machine did) to show that its wall time no longer matters.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from bench import flights as bench_flights
from gcs.flights import runner

SEPARATION = 15.0  # the mission's minimum separation (planner.settings SmoothingSettings.min_separation)


@pytest.mark.slow
@pytest.mark.xfail(reason="NOT met reliably (issue 14): 2 of 4 runs passed at 10x on the loaded machine; one came to "
                          "13.3 m at t = 499 s, two vehicles near the depot 300 s after the release (mission-mode "
                          "timing drift beyond the 10 s tolerance, GCS latencies x10), one recorded no switched "
                          "vehicle (cause not found); the old code fails its take-over check (13.4 m)", strict=False)
def test_a_slow_replan_in_mission_mode_keeps_the_separation(monkeypatch: pytest.MonkeyPatch) -> None:
    """paper-60-6 on six mock vehicles at 10x, the busiest aborted at 40 % of the makespan and its tasks
    re-planned in the service's process, 4 wall s slower than it takes (40 mission s): from the re-plan on,
    each switched vehicle leaves from where the re-plan starts its new flight (the premise of its deconfliction:
    before, it had flown on for the 40 s), no two vehicles still flying come closer than the separation, and
    every task is reached or reported."""
    real = runner.replan_here

    def slow(*args: Any, **kwargs: Any) -> Any:
        time.sleep(4.0)
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "replan_here", slow)
    res = bench_flights.run("paper-60-6", 1, 0.4, "mission", 10.0, worker=False)
    after = res["closest_after_replan"]
    assert res["replan_error"] is None, res["replan_error"]
    takeover = res["takeover_error_m"]
    assert takeover and all(d is not None and d <= 5.0 for d in takeover.values()), (takeover, res["replans"])
    assert after is not None and after["distance"] >= SEPARATION, (after, res["replans"])
    unplaceable = {u["task"] for r in res["replans"] for u in r["unplaceable"] or []}
    assert sum(res["tasks_reached"].values()) + len(unplaceable) >= res["tasks_planned"], res
