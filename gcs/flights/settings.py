"""Settings of flight operations (``[flights]`` in the service's TOML, ``GCS_FLIGHTS__*`` in the environment)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class FlightSettings(BaseModel):
    """Limits of the pre-flight checks, the link-loss policy and the monitoring's rates."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    home_limit: float = Field(20.0, gt=0, le=100_000, description="Metres a vehicle's home may lie from the depot.")
    battery_reserve: float = Field(
        20.0, ge=0, le=100, description="Percent of the battery that must be left when the route ends.")
    battery_unknown: Literal["refuse", "accept"] = Field(
        "refuse", description="A vehicle that reports no battery level: refused, or accepted with a note.")
    min_gps_fix: int = Field(3, ge=0, le=6, description="Lowest GPS_RAW_INT.fix_type accepted (3: 3D fix).")
    lost_after: float = Field(3.0, gt=0, le=600, description="Seconds without a HEARTBEAT before a link is lost.")
    on_lost: Literal["failsafe", "replan"] = Field(
        "failsafe", description="A lost link: leave it to the vehicle's own failsafe (reported), or also re-plan "
        "its unserved tasks onto the others.")
    replan: bool = Field(
        False, description="Re-plan the unserved tasks of a vehicle that is lost, aborted alone or below its battery "
        "reserve onto the vehicles still flying (uploaded and switched to in flight); a request may override it.")
    task_radius: float = Field(3.0, gt=0, le=100, description="Metres from a task at which it counts as reached.")
    abort_timeout: float = Field(10.0, gt=0, le=600, description="Seconds to see an abort's mode on the vehicle.")
    sample_hz: float = Field(2.0, gt=0, le=50, description="Flown-track samples stored per second per vehicle.")
    landed_height: float = Field(0.5, ge=0, le=10, description="Metres above home that count as on the ground.")
    start_timeout: float = Field(20.0, gt=0, le=600, description="Seconds for the checks and the start commands.")
    replan_lead: float = Field(
        10.0, ge=0, le=600, description="Trajectory mode: wall seconds after the event at which a re-planned "
        "trajectory takes over (the re-plan starts from where the plan puts each vehicle then and is spliced in).")
    replan_timing_tolerance: float = Field(
        10.0, ge=0, le=120, description="Mission mode: seconds either way a vehicle may run off its re-planned "
        "clock (it flies its route at the mission's speeds, not the plan's clock); a re-planned flight keeps the "
        "separation from every other over that window.")
    switch_attempts: int = Field(
        3, ge=1, le=10, description="Tries of a re-planned vehicle's in-flight upload and switch before its "
        "failure is reported (a refusal is not tried again).")
    replan_worker: bool = Field(
        True, description="Re-plan in a worker process of the flight's own (started with it), not in the service's "
        "process, where the re-plan competes with every link's reader thread for the interpreter.")
