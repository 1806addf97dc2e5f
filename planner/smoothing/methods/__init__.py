"""The four smoothing methods of Table 2 (adaptive in two variants) behind one small interface.

``SMOOTHERS`` is the registry, name -> factory of a ``Smoother`` from the stage-3 settings: the one
source of truth of the method names (``smoothing_method_names``), which the settings validate
against and the CLI and service offer.
"""

from __future__ import annotations

from collections.abc import Callable

from planner.settings import SmoothingSettings
from planner.smoothing.methods.adaptive import AdaptiveBSpline
from planner.smoothing.methods.base import Smoother
from planner.smoothing.methods.fixed_knot import FixedKnotBSpline
from planner.smoothing.methods.raw import RawPolyline
from planner.smoothing.methods.uniform import UniformBSpline

SmootherFactory = Callable[[SmoothingSettings], Smoother]

SMOOTHERS: dict[str, SmootherFactory] = {
    "raw": lambda s: RawPolyline(),
    "uniform": lambda s: UniformBSpline(),
    "fixed-knot": lambda s: FixedKnotBSpline(),
    "adaptive-paper": lambda s: AdaptiveBSpline(s, pull=False),
    "adaptive": lambda s: AdaptiveBSpline(s),
}


def smoothing_method_names() -> tuple[str, ...]:
    """The registered stage-3 methods, in Table 2's order."""
    return tuple(SMOOTHERS)


METHODS = smoothing_method_names()


def make_smoother(method: str, settings: SmoothingSettings) -> Smoother:
    """The smoother named ``method`` (one of ``smoothing_method_names()``)."""
    factory = SMOOTHERS.get(method)
    if factory is None:
        raise ValueError(f"smoothing method: unknown {method!r}; choose one of {', '.join(SMOOTHERS)}")
    return factory(settings)


__all__ = ["METHODS", "SMOOTHERS", "AdaptiveBSpline", "FixedKnotBSpline", "RawPolyline", "Smoother",
           "UniformBSpline", "make_smoother", "smoothing_method_names"]
