"""The one name for JSON the service does not type further: bodies from the wire, JSON columns, documents it
writes (GeoJSON, QGC plans, Plotly figures). Each is validated or built where it is used."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, TypeAlias

JsonObject = dict[str, Any]  # Any: a JSON value of any shape (the true boundary: the wire and the files)

JsonValue: TypeAlias = "str | int | float | bool | Sequence[JsonValue] | Mapping[str, JsonValue] | None"
"""A JSON value the service builds itself (read-only views, so a ``list[float]`` is one)."""
