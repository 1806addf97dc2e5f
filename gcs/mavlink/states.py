"""How one vehicle's upload stands: its activity while it runs, its outcome, and each plan type's result.

One definition for the link layer (``gcs.mavlink.upload``), the service's jobs and the API's schemas; this
module imports nothing heavy, so the API can type its bodies with it without loading the link layer.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Literal


class UploadState(Enum):
    """The outcome for one vehicle."""

    VERIFIED = "verified"  # uploaded and read back identical
    FAILED = "failed"  # a transfer failed (the vehicle keeps its previous plan), or the ceiling was not confirmed
    MISMATCH = "mismatch"  # accepted, but the read-back differs: do not fly it
    REFUSED = "refused"  # the plan could not become a mission for this vehicle (too large, ...)
    NO_LINK = "no-link"  # could not connect / no heartbeat
    CANCELLED = "cancelled"


class VehicleActivity(Enum):
    """Where one vehicle's upload is before it has an outcome (the service reports these as it goes)."""

    PENDING = "pending"  # accepted, not started
    IDLE = "idle"  # the UAV has no tasks in the plan: nothing is uploaded to it
    CONNECTING = "connecting"
    UPLOADING = "uploading"
    VERIFYING = "verifying"


PartState = Literal["verified", "refused", "skipped", "mismatch", "failed"]
"""What a vehicle holds of one plan type (mission, fence, rally) or the fence ceiling parameter."""


@dataclass(frozen=True)
class PartResult:
    """One plan type's (or the ceiling parameter's) result on one vehicle, with the reason when not verified."""

    state: PartState
    reason: str | None = None

    @property
    def text(self) -> str:
        """The sentence ``gcs upload`` prints for it."""
        if self.state == "skipped":
            return f"not uploaded ({self.reason})"
        if self.state == "refused":
            return f"refused by the vehicle ({self.reason})"
        if self.state == "failed":
            return self.reason or "failed"
        return self.state
