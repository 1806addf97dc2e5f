"""GeoJSON footprints and no-fly zones -> mission obstacles (prisms and cylinders in local metres).

A FeatureCollection as OpenStreetMap exports and city datasets have it: Polygon / MultiPolygon
building footprints with ``height`` / ``min_height`` (metres) or ``building:levels`` /
``building:min_level`` (storeys, times ``storey_height``), and no-fly zones (``"kind":
"no_fly_zone"`` or ``"no_fly": true``): polygons, or a Point with ``radius``, each with an optional
``floor`` / ``ceiling``. Coordinates are [lon, lat] as GeoJSON says.

Over a DEM (``ground``, a ``planner.world.terrain.Heightfield``) heights are measured from the
ground the feature stands on, and the obstacle is made to contain the real solid whatever the
dataset's convention (OSM measures ``height`` from the lowest ground contact, some city models
from the mean or the highest): the top is ``height`` above the *highest* ground under the
footprint, the bottom ``min_height`` above the *lowest* (an upper / lower bound of the bilinear DEM
over the cells meeting the footprint's bounding box). No-fly limits are AGL by default (``floor_ref``
/ ``ceiling_ref``: ``agl`` or ``amsl``; ED-269 ``lowerLimit`` / ``upperLimit`` with
``lowerVerticalReference`` / ``upperVerticalReference`` and ``uomDimensions`` M / FT are read too);
an AGL floor is taken over the lowest ground, an AGL ceiling over the highest, so the zone only grows.

Invalid rings are repaired with shapely's ``make_valid`` and reported (a warning at the feature's
path); holes (courtyards) are cut out by splitting the footprint into hole-free simple polygons
whose union is the footprint, so the planner's prisms stay simple polygons. Pure: the caller reads
the file (``gcs import``).
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry import LineString, MultiPolygon, Polygon
from shapely.ops import split
from shapely.validation import explain_validity

if TYPE_CHECKING:
    from planner.geo import GeoFrame, Issue
    from planner.world.terrain import Heightfield

NO_FLY_KINDS = {"no_fly_zone", "no-fly-zone", "nofly", "no_fly", "restricted"}


class GeoJsonSettings(BaseModel):
    """How footprints are read: storey height, what to do with a footprint that has no height."""

    model_config = ConfigDict(extra="forbid")

    storey_height: float = Field(3.0, gt=0, le=20, description="Metres per building:levels storey.")
    default_height: float | None = Field(
        None, gt=0, le=1000,
        description="Height of a footprint with no height tag (none: such a footprint is an error).",
    )
    no_fly_ceiling: float = Field(10_000.0, gt=0, description="Top of a no-fly zone without a ceiling, metres.")
    min_area: float = Field(0.01, ge=0, description="Footprint pieces smaller than this (m^2) are dropped, reported.")


_NUMBER = re.compile(r"^\s*([-+]?\d+(?:\.\d+)?)\s*(m|meters|metres)?\s*$")


def _number(value: object) -> float | None:
    """A height tag: a JSON number or an OSM-style string ("12", "12.5 m")."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, str):
        m = _NUMBER.match(value)
        return float(m.group(1)) if m else None
    return None


def _rings_of(geometry: dict[str, Any]) -> list[list[Any]] | None:
    """The polygons (each a list of rings) of a Polygon / MultiPolygon geometry, or None."""
    kind = geometry.get("type")
    coords = geometry.get("coordinates")
    if not isinstance(coords, list):
        return None
    if kind == "Polygon":
        return [coords]
    if kind == "MultiPolygon":
        return [p for p in coords if isinstance(p, list)]
    return None


def _ring_ok(ring: object) -> bool:
    return isinstance(ring, list) and len(ring) >= 3 and all(
        isinstance(c, list) and len(c) >= 2 and _coordinate(c[0]) and _coordinate(c[1]) for c in ring
    )


def _coordinate(v: object) -> bool:
    """A JSON number (not a bool, not a string), finite: what a GeoJSON position holds."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _without_holes(poly: Polygon) -> list[Polygon]:
    """Hole-free simple polygons whose union is ``poly``: cut through each hole by a vertical line."""
    if not poly.interiors:
        return [poly]
    hole = poly.interiors[0]
    x0, _, x1, _ = hole.bounds
    _, y0, _, y1 = poly.bounds
    cx = (x0 + x1) / 2.0
    pieces = split(poly, LineString([(cx, y0 - 1.0), (cx, y1 + 1.0)]))
    out: list[Polygon] = []
    for piece in shapely.get_parts(pieces):
        if isinstance(piece, Polygon) and piece.area > 0:
            out.extend(_without_holes(piece))
    return out


def _polygons(geom: object) -> list[Polygon]:
    return [g for g in shapely.get_parts(geom) if isinstance(g, Polygon) and not g.is_empty]


_Parsed = tuple[int, str, dict[str, Any], list[list[tuple[int, int]]] | None, list[float] | None]
"""A checked feature: (index, "circle" / "no_fly" / "building", properties, ring spans into the vertex
lists per polygon, the [lon, lat] of a circle's centre)."""


def obstacles_from_geojson(
    collection: object, frame: GeoFrame, settings: GeoJsonSettings | None = None, path: str = "geojson",
    ground: Heightfield | None = None,
) -> tuple[list[dict[str, Any]], list[Issue]]:
    """The obstacles (mission JSON dicts, local metres) of a FeatureCollection, and every issue found.

    ``ground``: the mission's DEM; heights are then above the ground under each footprint (module doc).
    """
    from planner.geo import Issue

    s = settings or GeoJsonSettings()
    issues: list[Issue] = []
    if not isinstance(collection, dict) or collection.get("type") != "FeatureCollection":
        why = 'a GeoJSON FeatureCollection is expected ({"type": "FeatureCollection", "features": [...]})'
        return [], [Issue(path, "wrong_type", why)]
    features = collection.get("features")
    if not isinstance(features, list):
        return [], [Issue(f"{path}.features", "wrong_type", "features must be a list")]

    parsed, lon, lat = _checked_features(features, path, issues)
    if any(i.severity == "error" for i in issues):
        return [], issues
    # Every footprint built at once, the simple ones (one valid polygon, no hole) read at once.
    xy = frame.to_local(np.asarray(lat), np.asarray(lon), np.full(len(lat), frame.alt0))[..., :2] if lon else \
        np.zeros((0, 2))
    footprints = _footprints(xy, parsed)
    simple = _simple_rings(footprints)
    obstacles: list[dict[str, Any]] = []
    for (k, what, props, _, point), base in zip(parsed, _obstacle_ids(parsed), strict=True):
        where = f"{path}.features[{k}]"
        z = _heights(where, what, props, s, issues)
        if z is None:
            continue
        if what == "circle":
            assert point is not None
            obstacles.extend(_circle(base, props, point, z, frame, ground, where, issues))
        elif k in simple:
            obstacles.extend(_simple_prism(base, simple[k], z, s, frame, ground, where, issues))
        else:
            obstacles.extend(_prisms(base, footprints[k], z, s, frame, ground, where, issues))
    return obstacles, issues


def _checked_features(
    features: list[Any], path: str, issues: list[Issue]
) -> tuple[list[_Parsed], list[float], list[float]]:
    """Every feature checked (problems into ``issues``), and every vertex (lon, lat) for one conversion."""
    lon: list[float] = []
    lat: list[float] = []
    parsed: list[_Parsed] = []
    for k, f in enumerate(features):
        entry = _check_feature(k, f, f"{path}.features[{k}]", lon, lat, issues)
        if entry is not None:
            parsed.append(entry)
    return parsed, lon, lat


def _obstacle_ids(parsed: list[_Parsed]) -> list[str]:
    """Each feature's obstacle id: its ``id`` / ``@id`` (``@k`` appended to a repeat), else ``geojson[k]``."""
    used: set[str] = set()
    out: list[str] = []
    for k, _, props, _, _ in parsed:
        fid = props.get("id", props.get("@id", None))
        base = str(fid) if fid is not None else f"geojson[{k}]"
        if base in used:
            base = f"{base}@{k}"
        used.add(base)
        out.append(base)
    return out


def _footprints(xy: NDArray[np.float64], parsed: list[_Parsed]) -> dict[int, list[Polygon]]:
    """Each footprint feature's polygons (feature index -> polygons), built by one vectorised shapely call:
    the features' rings are consecutive spans of ``xy``, each polygon's shell first, then its holes."""
    spans = [(k, rings) for k, _, _, index, _ in parsed if index is not None for rings in index]
    if not spans:
        return {}
    lengths = np.array([b - a for _, rings in spans for a, b in rings], dtype=np.int64)
    starts = np.array([a for _, rings in spans for a, _ in rings], dtype=np.int64)
    vertex = np.repeat(starts - np.cumsum(np.r_[0, lengths[:-1]]), lengths) + np.arange(int(lengths.sum()))
    rings = shapely.linearrings(xy[vertex], indices=np.repeat(np.arange(len(lengths)), lengths))
    polygon_of_ring = np.repeat(np.arange(len(spans)), [len(r) for _, r in spans])
    polygons = shapely.polygons(rings, indices=polygon_of_ring)
    out: dict[int, list[Polygon]] = {}
    for (k, _), poly in zip(spans, polygons, strict=True):
        out.setdefault(k, []).append(poly)
    return out


_Simple = tuple[NDArray[np.float64], float, tuple[float, float, float, float]]
"""A simple footprint, read: its ring (open, local metres, repeated points removed), area and bounds."""


def _simple_rings(footprints: dict[int, list[Polygon]]) -> dict[int, _Simple]:
    """The footprints that are one valid polygon without holes (most buildings), read by vectorised calls; what
    ``_prisms`` would make of them, without its per-polygon repairs and cuts."""
    keys = [k for k, polys in footprints.items() if len(polys) == 1]
    if not keys:
        return {}
    geoms = np.array([footprints[k][0] for k in keys], dtype=object)
    ok = shapely.is_valid(geoms) & ~shapely.is_empty(geoms) & (shapely.get_num_interior_rings(geoms) == 0)
    kept = shapely.remove_repeated_points(geoms[ok], 1e-6)
    if len(kept) == 0:
        return {}
    coords, owner = shapely.get_coordinates(shapely.get_exterior_ring(kept), return_index=True)
    cut = np.searchsorted(owner, np.arange(1, len(kept)))
    area, bounds = shapely.area(kept), shapely.bounds(kept)
    return {k: (ring[:-1], float(a), (b[0], b[1], b[2], b[3]))
            for k, ring, a, b in zip(np.asarray(keys)[ok].tolist(), np.split(coords, cut), area, bounds.tolist(),
                                     strict=True)}


def _simple_prism(base: str, simple: _Simple, z: Limits, s: GeoJsonSettings, frame: GeoFrame,
                  ground: Heightfield | None, where: str, issues: list[Issue]) -> list[dict[str, Any]]:
    """``_prisms`` of a simple footprint: its one prism, or none when it has no area (reported)."""
    from planner.geo import Issue

    ring, area, bounds = simple
    if area < s.min_area:
        issues.append(Issue(f"{where}.geometry", "degenerate_polygon",
                            f"the footprint has no area (below {s.min_area} m^2) and was not added", "warning"))
        return []
    placed = _placed(z, bounds, ground, frame, where, issues)
    if placed is None:
        return []
    return [{"kind": "prism", "id": base, "polygon": [[round(float(x), 4), round(float(y), 4)] for x, y in ring],
             "z_min": placed[0], "z_max": placed[1]}]


def _check_feature(k: int, f: object, where: str, lon: list[float], lat: list[float],
                   issues: list[Issue]) -> _Parsed | None:
    """One feature checked (issues appended), its footprint's vertices appended to ``lon`` / ``lat``;
    None when it is no obstacle or is in error."""
    from planner.geo import Issue

    if not isinstance(f, dict) or f.get("type") != "Feature":
        issues.append(Issue(where, "wrong_type", "each entry must be a GeoJSON Feature"))
        return None
    props = f.get("properties") or {}
    geometry = f.get("geometry")
    if not isinstance(props, dict) or not isinstance(geometry, dict):
        issues.append(Issue(where, "wrong_type", "a feature needs a geometry object and properties"))
        return None
    kind = str(props.get("kind", "")).lower()
    no_fly = kind in NO_FLY_KINDS or props.get("no_fly") is True
    if geometry.get("type") == "Point" and no_fly:
        c = geometry.get("coordinates")
        if not (isinstance(c, list) and len(c) >= 2 and _ring_ok([c, c, c])):
            issues.append(Issue(f"{where}.geometry.coordinates", "wrong_type", "a Point is [lon, lat]"))
            return None
        return (k, "circle", props, None, [float(c[0]), float(c[1])])
    if geometry.get("type") == "Point" and kind in {"depot", "task"}:
        return None  # nodes: read by the importer, not obstacles
    polys = _rings_of(geometry)
    if polys is None:
        issues.append(Issue(f"{where}.geometry.type", "unknown_kind",
                            f"geometry {geometry.get('type')!r} is not a footprint: use Polygon or MultiPolygon "
                            "(or a Point with a radius for a no-fly circle)"))
        return None
    multi = geometry.get("type") == "MultiPolygon"
    index: list[list[tuple[int, int]]] = []
    for pj, rings in enumerate(polys):
        if not _rings_checked(rings, f"{where}.geometry.coordinates[{pj}]" if multi else
                              f"{where}.geometry.coordinates", f"{where}.geometry.coordinates", issues):
            return None
        idx: list[tuple[int, int]] = []
        for ring in rings:
            r0 = len(lon)
            lon.extend(float(c[0]) for c in ring)
            lat.extend(float(c[1]) for c in ring)
            idx.append((r0, len(lon)))
        index.append(idx)
    return (k, "no_fly" if no_fly else "building", props, index, None)


def _rings_checked(rings: list[Any], ring_path: str, coords_path: str, issues: list[Issue]) -> bool:
    """Whether every ring of one polygon is well formed with [lon, lat] positions in degrees; the first
    fault found is appended to ``issues``."""
    from planner.geo import Issue

    for rj, ring in enumerate(rings):
        if not _ring_ok(ring):
            issues.append(Issue(f"{ring_path}[{rj}]", "wrong_type",
                                "a ring is a list of at least 3 [lon, lat] positions"))
            return False
        for c in ring:
            if not (-180 <= c[0] <= 180 and -90 <= c[1] <= 90):
                issues.append(Issue(coords_path, "out_of_range",
                                    f"position {c[:2]} is not [lon, lat] in degrees (GeoJSON order is lon, lat)"))
                return False
    return True


def _circle(base: str, props: dict[str, Any], point: list[float], z: Limits, frame: GeoFrame,
            ground: Heightfield | None, where: str, issues: list[Issue]) -> list[dict[str, Any]]:
    """A no-fly circle's cylinder (none when its radius or limits are wrong: issue appended)."""
    from planner.geo import Issue

    radius = _number(props.get("radius"))
    if radius is None or radius <= 0:
        kind_r = "missing" if "radius" not in props else "out_of_range"
        issues.append(Issue(f"{where}.properties.radius", kind_r, "a no-fly circle needs a radius > 0 (metres)"))
        return []
    cx, cy = (float(v) for v in frame.to_local(point[1], point[0], frame.alt0)[:2])
    placed = _placed(z, (cx - radius, cy - radius, cx + radius, cy + radius), ground, frame, where, issues)
    if placed is None:
        return []
    z_min, z_max = placed
    return [{"kind": "cylinder", "id": base, "center": [cx, cy], "radius": radius, "z_min": z_min, "z_max": z_max}]


def _prisms(base: str, shapes: list[Polygon], z: Limits, s: GeoJsonSettings, frame: GeoFrame,
            ground: Heightfield | None, where: str, issues: list[Issue]) -> list[dict[str, Any]]:
    """A footprint's prisms: repaired if invalid, holes cut out, slivers dropped (each reported)."""
    from planner.geo import Issue

    geom: Polygon | MultiPolygon = shapes[0] if len(shapes) == 1 else MultiPolygon(shapes)
    if not geom.is_valid:
        reason = explain_validity(geom)
        geom_parts = _polygons(shapely.make_valid(geom))
        issues.append(Issue(f"{where}.geometry", "repaired",
                            f"invalid footprint ({reason}) repaired with make_valid into "
                            f"{len(geom_parts)} polygon(s)", "warning"))
    else:
        geom_parts = _polygons(geom)
    pieces: list[Polygon] = []
    for part in geom_parts:
        part = shapely.remove_repeated_points(part, 1e-6)
        pieces.extend(p for p in _without_holes(part) if p.area >= s.min_area)
    if not pieces:
        issues.append(Issue(f"{where}.geometry", "degenerate_polygon",
                            f"the footprint has no area (below {s.min_area} m^2) and was not added", "warning"))
        return []
    placed = _placed(z, shapely.MultiPolygon(pieces).bounds, ground, frame, where, issues)
    if placed is None:
        return []
    z_min, z_max = placed
    out: list[dict[str, Any]] = []
    for j, piece in enumerate(pieces):
        ring = np.asarray(piece.exterior.coords)[:-1]
        out.append({"kind": "prism", "id": base if len(pieces) == 1 else f"{base}#{j}",
                    "polygon": [[round(float(x), 4), round(float(y), 4)] for x, y in ring],
                    "z_min": z_min, "z_max": z_max})
    return out


Limits = tuple[float, str, float, str]
"""(bottom, its reference, top, its reference): references ``ground`` (above the ground) or ``amsl``."""

_REFS = {"agl": "ground", "gnd": "ground", "sfc": "ground", "ground": "ground", "amsl": "amsl", "msl": "amsl"}
_FEET = 0.3048


def _placed(z: Limits, bbox: tuple[float, float, float, float], ground: Heightfield | None, frame: GeoFrame,
            where: str, issues: list[Issue]) -> tuple[float, float] | None:
    """Local (z_min, z_max) of limits over the ground under ``bbox``: the bottom over its lowest point,
    the top over its highest, so the obstacle contains the real solid (module doc)."""
    from planner.geo import Issue

    lo, lo_ref, hi, hi_ref = z
    g_lo = g_hi = 0.0
    if ground is not None and "ground" in (lo_ref, hi_ref):
        pad = 1e-3  # the polygon's vertices are rounded to 0.1 mm when written
        span = ground.range_under(bbox[0] - pad, bbox[1] - pad, bbox[2] + pad, bbox[3] + pad)
        if span is None:
            issues.append(Issue(f"{where}.geometry", "outside_terrain",
                                "the feature is outside the terrain model (the DEM covers the mission's bounds)"))
            return None
        g_lo, g_hi = span
    z_min = lo + g_lo if lo_ref == "ground" else lo - frame.alt0
    z_max = hi + g_hi if hi_ref == "ground" else hi - frame.alt0
    if not z_max > z_min:
        issues.append(Issue(f"{where}.properties", "invalid_value",
                            f"the top (z {z_max:.2f} m) is not above the bottom (z {z_min:.2f} m) over this ground"))
        return None
    return z_min, z_max


def _heights(where: str, what: str, props: dict[str, Any], s: GeoJsonSettings,
             issues: list[Issue]) -> Limits | None:
    """The limits of a footprint (above its ground) or a no-fly zone (AGL or AMSL), or None after an error."""
    from planner.geo import Issue

    def tag(name: str) -> float | None:
        if name not in props or props[name] is None:
            return None
        v = _number(props[name])
        if v is None or v < 0:
            issues.append(Issue(f"{where}.properties.{name}", "invalid_value",
                                f"{name} {props[name]!r} is not a non-negative number of metres / storeys"))
            raise _Bad
        return v

    try:
        if what in ("no_fly", "circle"):
            return _zone_limits(where, props, s, tag, issues)
        else:
            height, levels = tag("height"), tag("building:levels")
            lo_h, lo_levels = tag("min_height"), tag("building:min_level")
            if height is not None:
                hi = height
            elif levels is not None:
                hi = levels * s.storey_height
            elif s.default_height is not None:
                hi = s.default_height
                issues.append(Issue(f"{where}.properties", "default_height",
                                    f"no height tag: the default height {s.default_height:g} m was used", "warning"))
            else:
                issues.append(Issue(f"{where}.properties.height", "missing",
                                    "a footprint needs height, building:levels (or a default_height setting)"))
                return None
            lo = lo_h if lo_h is not None else (lo_levels * s.storey_height if lo_levels is not None else 0.0)
    except _Bad:
        return None
    if not hi > lo:
        issues.append(Issue(f"{where}.properties", "invalid_value",
                            f"the top {hi:g} m is not above the bottom {lo:g} m"))
        return None
    return lo, "ground", hi, "ground"


def _zone_limits(where: str, props: dict[str, Any], s: GeoJsonSettings, tag: Any,
                 issues: list[Issue]) -> Limits | None:
    """A no-fly zone's floor / ceiling: ``floor`` / ``ceiling`` (metres) with ``floor_ref`` / ``ceiling_ref``
    (``agl``, the default, or ``amsl``), or ED-269's ``lowerLimit`` / ``upperLimit`` with their vertical
    references and ``uomDimensions``."""
    from planner.geo import Issue

    def ref(name: str, default: str) -> str:
        raw = props.get(name)
        if raw is None:
            return default
        r = _REFS.get(str(raw).strip().lower())
        if r is None:
            issues.append(Issue(f"{where}.properties.{name}", "unknown_altitude_reference",
                                f"unknown altitude reference {raw!r}; one of agl (ground), amsl"))
            raise _Bad
        return r

    unit = str(props.get("uomDimensions", "M")).strip().upper()
    if unit not in ("M", "FT"):
        issues.append(Issue(f"{where}.properties.uomDimensions", "invalid_choice",
                            f"uomDimensions {props['uomDimensions']!r}: one of M, FT"))
        raise _Bad
    scale = _FEET if unit == "FT" else 1.0
    floor = tag("floor")
    floor_ref = ref("floor_ref", "ground")
    if floor is None and "lowerLimit" in props:
        floor, floor_ref = (tag("lowerLimit") or 0.0) * scale, ref("lowerVerticalReference", "ground")
    ceiling = tag("ceiling")
    ceiling_ref = ref("ceiling_ref", "ground")
    if ceiling is None and "upperLimit" in props:
        ceiling, ceiling_ref = (tag("upperLimit") or 0.0) * scale, ref("upperVerticalReference", "ground")
    if ceiling is None:
        ceiling, ceiling_ref = s.no_fly_ceiling, "ground"
    if floor is None:
        floor, floor_ref = 0.0, "ground"
    if floor_ref == ceiling_ref and not ceiling > floor:
        issues.append(Issue(f"{where}.properties", "invalid_value",
                            f"the ceiling {ceiling:g} m is not above the floor {floor:g} m"))
        return None
    return floor, floor_ref, ceiling, ceiling_ref


class _Bad(Exception):
    pass
