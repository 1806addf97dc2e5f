"""A smoothed leg as bytes and back, exactly: what a path store keeps so a later run need not smooth it again.

The encoding is a JSON header (the leg's scalars, the spline's degree, array lengths) followed by the
knots, control points, corners, raw polyline and the curve's arc-length table as little-endian
float64. JSON writes floats by ``repr``, which reads back to the same bits, so a decoded leg flies,
times and reports like the one that was encoded. The arc-length table is kept because rebuilding it
costs more than smoothing's bookkeeping saves elsewhere: at 1,000 legs about 2.5 CPU s a run.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np
from scipy.interpolate import BSpline

from planner.smoothing.curve import Curve
from planner.smoothing.types import SmoothedLeg

LEG_FORMAT = 2
"""Bumped when the encoding or what a smoothed leg means changes: stores key legs by it, old ones are not read."""

_SCALARS = ("method", "length", "raw_length", "max_curvature", "min_clearance", "certified_margin", "fallback",
            "repairs", "curvature_over_limit", "tangents_kept", "compute_time")
_HEAD = struct.Struct("<I")


def encode_leg(leg: SmoothedLeg) -> bytes:
    """``leg`` as bytes (``decode_leg`` gives it back)."""
    spline = leg.curve.spline
    xi, arc = leg.curve.arc_table()
    arrays = [np.asarray(a, dtype="<f8") for a in (spline.t, spline.c, leg.curve.corners, leg.raw, xi, arc)]
    head: dict[str, Any] = {name: getattr(leg, name) for name in _SCALARS}
    head |= {"format": LEG_FORMAT, "degree": int(spline.k), "sizes": [int(a.size) for a in arrays]}
    text = json.dumps(head).encode()
    return b"".join([_HEAD.pack(len(text)), text, *(np.ascontiguousarray(a).tobytes() for a in arrays)])


def decode_leg(blob: bytes) -> SmoothedLeg:
    """The leg ``encode_leg`` wrote; ``ValueError`` for bytes of another format."""
    (n,) = _HEAD.unpack_from(blob)
    head = json.loads(blob[_HEAD.size : _HEAD.size + n])
    if head.get("format") != LEG_FORMAT:
        raise ValueError(f"stored leg: format {head.get('format')!r}, this planner reads {LEG_FORMAT}")
    at = _HEAD.size + n
    parts = []
    for size in head["sizes"]:
        parts.append(np.frombuffer(blob, dtype="<f8", count=size, offset=at).astype(np.float64))
        at += 8 * size
    knots, ctrl, corners, raw, xi, arc = parts
    curve = Curve(BSpline(knots, ctrl.reshape(-1, 3), head["degree"]), corners, (xi, arc))
    return SmoothedLeg(curve=curve, raw=raw.reshape(-1, 3), **{name: head[name] for name in _SCALARS})
