"""The four smoothing methods of Table 2 (adaptive in two variants) behind one small interface."""

from __future__ import annotations

from planner.settings import SmoothingSettings
from planner.smoothing.methods.adaptive import AdaptiveBSpline
from planner.smoothing.methods.base import Smoother
from planner.smoothing.methods.fixed_knot import FixedKnotBSpline
from planner.smoothing.methods.raw import RawPolyline
from planner.smoothing.methods.uniform import UniformBSpline

METHODS = ("raw", "uniform", "fixed-knot", "adaptive-paper", "adaptive")


def make_smoother(method: str, settings: SmoothingSettings) -> Smoother:
    """The smoother named ``method`` (one of ``METHODS``)."""
    if method == "adaptive":
        return AdaptiveBSpline(settings)
    if method == "adaptive-paper":
        return AdaptiveBSpline(settings, pull=False)
    if method == "fixed-knot":
        return FixedKnotBSpline()
    if method == "uniform":
        return UniformBSpline()
    if method == "raw":
        return RawPolyline()
    raise ValueError(f"smoothing method: unknown {method!r}; choose one of {', '.join(METHODS)}")


__all__ = ["METHODS", "AdaptiveBSpline", "FixedKnotBSpline", "RawPolyline", "Smoother", "UniformBSpline",
           "make_smoother"]
