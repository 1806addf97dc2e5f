"""The one name for JSON the service does not type further: bodies from the wire, JSON columns, documents it
writes (GeoJSON, QGC plans, Plotly figures). Each is validated or built where it is used."""

from __future__ import annotations

from typing import Any

JsonObject = dict[str, Any]  # Any: a JSON value of any shape (the true boundary: the wire and the files)
