"""Stage 3: adaptive cubic B-spline smoothing with clearance repair, time scaling, endurance
re-check and fleet deconfliction (paper section 3.4, eq. 22-25)."""

from __future__ import annotations

from planner.smoothing.curve import Curve
from planner.smoothing.leg import smooth_leg
from planner.smoothing.methods import METHODS, Smoother, make_smoother, smoothing_method_names
from planner.smoothing.stage import SmoothingResult, UavTrajectory, smooth_routes
from planner.smoothing.timescale import LegProfile, time_scale
from planner.smoothing.trajectory import TimedRoute
from planner.smoothing.types import SmoothedLeg

__all__ = [
    "METHODS",
    "Curve",
    "LegProfile",
    "SmoothedLeg",
    "Smoother",
    "SmoothingResult",
    "TimedRoute",
    "UavTrajectory",
    "make_smoother",
    "smooth_leg",
    "smooth_routes",
    "smoothing_method_names",
    "time_scale",
]
