"""WGS84 <-> the mission's local frame, and the geographic forms of a mission resolved at the edge.

The local frame (the contract's ENU metres at ``origin``): x east and y north are the ENU
coordinates (pymap3d, the WGS84 ellipsoid) of the point's foot at the origin's altitude, and z is
the altitude above ``origin.alt`` along the local vertical. So a constant z is a constant AMSL
altitude (the flat ground of the contract stays level far from the origin, instead of rising with
the tangent plane: 31 m at 20 km) and the conversion is an exact bijection; the inverse is a
fixed-point iteration that converges to far below a micrometre in three steps.

``resolve`` turns every geographic position of a decoded mission ({"lat", "lon", "alt", "alt_ref"}
for 3D positions, {"lat", "lon"} for footprint vertices and cylinder centres) into local metres, once,
before the planner sees it; the given form is kept next to the local one (``Depot.geo``,
``Task.geo``). Pure: no I/O. The terrain, when a mission has one, comes in as a ``Ground`` function.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pymap3d
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Ground = Callable[[FloatArray, FloatArray], FloatArray]
"""Ground height (local z, metres) at local (x, y) arrays; flat ground is z = 0 everywhere."""

ALTITUDE_REFERENCES = ("amsl", "agl", "relative")
COARSE_FAR_FIELD = False  # the staircase coarse away from the mission (terrain.FarField; bench.terrain_plan)
OUTLINE_CELLS = 0.0  # > 0: staircase outlines simplified outwards by that many cells (bench.terrain_plan)
_ITERATIONS = 6


@dataclass(frozen=True)
class GeoFrame:
    """The mission's local frame anchored at (lat0, lon0) with z = 0 at ``alt0`` metres AMSL."""

    lat0: float
    lon0: float
    alt0: float

    def to_local(self, lat: Any, lon: Any, alt: Any) -> FloatArray:
        """Geodetic (degrees, degrees, metres AMSL) arrays -> (..., 3) local x, y, z metres."""
        la, lo, al = (np.asarray(v, dtype=np.float64) for v in (lat, lon, alt))
        e, n, _ = pymap3d.geodetic2enu(la, lo, np.full_like(la, self.alt0), self.lat0, self.lon0, self.alt0)
        return np.stack(np.broadcast_arrays(np.asarray(e), np.asarray(n), al - self.alt0), axis=-1)

    def to_geodetic(self, local: Any) -> FloatArray:
        """(..., 3) local metres -> (..., 3) (lat degrees, lon degrees, alt metres AMSL)."""
        p = np.asarray(local, dtype=np.float64)
        x, y = p[..., 0], p[..., 1]
        # Start from the tangent-plane point, then correct the foot's (e, n) onto (x, y): the first
        # guess is off by about d^3 / 2R^2 (0.1 m at 20 km), each step divides that by ~100.
        lat, lon, _h = pymap3d.enu2geodetic(x, y, np.zeros_like(x), self.lat0, self.lon0, self.alt0)
        lat, lon = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
        for _ in range(_ITERATIONS):
            e, n, _u = pymap3d.geodetic2enu(lat, lon, np.full_like(lat, self.alt0), self.lat0, self.lon0, self.alt0)
            m_lat = 111_132.954 - 559.822 * np.cos(2.0 * np.radians(lat))  # metres per degree at the foot
            m_lon = np.maximum(111_412.84 * np.cos(np.radians(lat)), 1e-6)
            lat = lat + (y - np.asarray(n)) / m_lat
            lon = lon + (x - np.asarray(e)) / m_lon
        lon = (lon + 180.0) % 360.0 - 180.0
        return np.stack([lat, lon, p[..., 2] + self.alt0], axis=-1)


# ----------------------------------------------------------------------------------------------
# Resolving the geographic forms of a decoded mission


@dataclass(frozen=True)
class Issue:
    """A problem found while resolving geographic input: JSON path, kind, sentence, severity."""

    path: str
    kind: str
    message: str
    severity: Literal["error", "warning"] = "error"


def is_geo(value: object) -> bool:
    """Whether a JSON value is a geographic position (an object with lat / lon), not local metres."""
    return isinstance(value, dict) and ("lat" in value or "lon" in value)


def has_geographic(data: dict[str, Any]) -> bool:
    """Whether a decoded mission uses any geographic form (positions, a GeoJSON block, a DEM)."""
    if data.get("geojson") is not None:
        return True
    terrain = data.get("terrain")
    if isinstance(terrain, dict) and terrain.get("kind") == "dem":
        return True
    depot = data.get("depot")
    if isinstance(depot, dict) and is_geo(depot.get("position")):
        return True
    for t in data.get("tasks") or [] if isinstance(data.get("tasks"), list) else []:
        if isinstance(t, dict) and is_geo(t.get("position")):
            return True
    for o in data.get("obstacles") or [] if isinstance(data.get("obstacles"), list) else []:
        if isinstance(o, dict) and any(_holds_geo(o.get(k)) for k in ("min", "max", "center", "polygon", "vertices")):
            return True
    return False


def _holds_geo(value: object) -> bool:
    return is_geo(value) or (isinstance(value, list) and any(is_geo(v) for v in value))


class _Resolver:
    def __init__(self, data: dict[str, Any], ground: Ground | None) -> None:
        self.data = data
        self.ground = ground
        self.issues: list[Issue] = []
        self.frame: GeoFrame | None = None
        self.depot_z: float | None = None
        self.default_ref = data.get("altitude_reference")
        self.refs: list[tuple[str, str]] = []  # (path, alt_ref) of 3D points other than the depot

    def error(self, path: str, kind: str, message: str) -> None:
        self.issues.append(Issue(path, kind, message))

    # -- one geographic value --------------------------------------------------------------------

    def latlon(self, path: str, value: dict[str, Any], allowed: set[str]) -> tuple[float, float] | None:
        ok = True
        for key in value:
            if key not in allowed:
                expected = ", ".join(sorted(allowed))
                self.error(f"{path}.{key}", "unknown_field", f"unknown field {key!r} (expected {expected})")
                ok = False
        out: list[float] = []
        for key, lim in (("lat", 90.0), ("lon", 180.0)):
            v = value.get(key)
            if v is None:
                self.error(f"{path}.{key}", "missing", f"a geographic position needs {key!r} (degrees WGS84)")
                ok = False
            elif isinstance(v, bool) or not isinstance(v, int | float):
                self.error(f"{path}.{key}", "wrong_type", f"{key} must be a number of degrees")
                ok = False
            elif not math.isfinite(v):
                self.error(f"{path}.{key}", "not_finite", "must be a finite number (NaN and infinity are not allowed)")
                ok = False
            elif not -lim <= v <= lim:
                self.error(f"{path}.{key}", "out_of_range", f"{key} {v} is outside -{lim:g}..{lim:g} degrees")
                ok = False
            else:
                out.append(float(v))
        return (out[0], out[1]) if ok else None

    def altitude(self, path: str, value: dict[str, Any], depot: bool) -> tuple[float, str] | None:
        alt = value.get("alt")
        ref = value.get("alt_ref", self.default_ref)
        ok = True
        if alt is None:
            self.error(f"{path}.alt", "missing", "a 3D geographic position needs 'alt' (metres)")
            ok = False
        elif isinstance(alt, bool) or not isinstance(alt, int | float) or not math.isfinite(alt):
            self.error(f"{path}.alt", "wrong_type" if not isinstance(alt, float) else "not_finite",
                       "alt must be a finite number of metres")
            ok = False
        elif not -1000.0 <= alt <= 20000.0:
            self.error(f"{path}.alt", "out_of_range", f"alt {alt} m is outside -1000..20000 m")
            ok = False
        if ref is None:
            self.error(f"{path}.alt_ref", "missing",
                       "say what alt is measured from: alt_ref 'amsl', 'agl' or 'relative' (to the depot), "
                       "or the mission's altitude_reference")
            return None
        if ref not in ALTITUDE_REFERENCES:
            self.error(f"{path}.alt_ref", "unknown_altitude_reference",
                       f"unknown altitude reference {ref!r}; one of amsl, agl, relative")
            return None
        if depot and ref == "relative":
            self.error(f"{path}.alt_ref", "invalid_choice",
                       "the depot cannot be relative to itself: give its altitude as amsl or agl")
            return None
        if not ok:
            return None
        assert isinstance(alt, int | float)
        return float(alt), str(ref)

    def point3(self, path: str, value: object, depot: bool = False) -> list[float] | None:
        """A 3D position: local [x, y, z] passes through; a geographic one is converted."""
        if not is_geo(value):
            return None
        assert isinstance(value, dict)
        ll = self.latlon(path, value, {"lat", "lon", "alt", "alt_ref"})
        az = self.altitude(path, value, depot)
        if ll is None or az is None or self.frame is None:
            return None
        alt, ref = az
        if path.startswith("tasks["):
            self.refs.append((path, ref))
        x, y, z = (float(c) for c in self.frame.to_local(ll[0], ll[1], self.frame.alt0))
        if ref == "amsl":
            z = alt - self.frame.alt0
        elif ref == "agl":
            z = self.ground_at(x, y) + alt
            if not math.isfinite(z):
                self.error(f"{path}", "outside_terrain", "the terrain model has no ground here (outside the DEM "
                           "grid, which covers the mission's bounds)")
                return None
        else:
            if self.depot_z is None:
                self.error(f"{path}.alt_ref", "invalid_value", "relative altitudes need a valid depot position")
                return None
            z = self.depot_z + alt
        return [x, y, z]

    def point2(self, path: str, value: object) -> list[float] | None:
        if not is_geo(value):
            return None
        assert isinstance(value, dict)
        ll = self.latlon(path, value, {"lat", "lon"})
        if ll is None or self.frame is None:
            return None
        x, y, _ = (float(c) for c in self.frame.to_local(ll[0], ll[1], self.frame.alt0))
        return [x, y]

    def ground_at(self, x: float, y: float) -> float:
        if self.ground is None:
            return 0.0
        return float(self.ground(np.array([x]), np.array([y]))[0])

    # -- the mission ------------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        data = self.data
        depot = data.get("depot")
        depot_pos = depot.get("position") if isinstance(depot, dict) else None
        if self.default_ref is not None and self.default_ref not in ALTITUDE_REFERENCES:
            self.error("altitude_reference", "unknown_altitude_reference",
                       f"unknown altitude reference {self.default_ref!r}; one of amsl, agl, relative")
            self.default_ref = None
        self._origin(data.get("origin"), depot_pos)
        if self.frame is None and "origin" in data:
            if has_geographic(data):
                self.issues.append(Issue("origin", "invalid_value",
                                         "geographic positions need a valid origin to be placed", "warning"))
            return data
        if self.frame is None:
            return data
        # The depot first: relative altitudes are measured from it.
        if isinstance(depot, dict):
            self._place_depot(depot, depot_pos)
        self._place_tasks(data.get("tasks"))
        obstacles = data.get("obstacles")
        if isinstance(obstacles, list):
            for k, o in enumerate(obstacles):
                if isinstance(o, dict):
                    self._obstacle(f"obstacles[{k}]", o)
        self._mixed()
        return data

    def _origin(self, origin: object, depot_pos: object) -> None:
        """The frame from the given origin (left unset when invalid), or one derived from the depot."""
        if origin is None:
            self._derive_origin(depot_pos)
        elif isinstance(origin, dict) and all(
            isinstance(origin.get(k), int | float) and not isinstance(origin.get(k), bool)
            for k in ("lat", "lon", "alt")
        ):
            lat, lon, alt = (float(origin[k]) for k in ("lat", "lon", "alt"))
            if -90 <= lat <= 90 and -180 <= lon <= 180 and all(map(math.isfinite, (lat, lon, alt))):
                self.frame = GeoFrame(lat, lon, alt)

    def _place_depot(self, depot: dict[str, Any], depot_pos: object) -> None:
        """The depot in local metres (its geographic position kept as ``geo``) and its altitude."""
        if is_geo(depot_pos):
            local = self.point3("depot.position", depot_pos, depot=True)
            if local is not None:
                depot["geo"] = depot_pos
                depot["position"] = local
                self.depot_z = local[2]
        elif isinstance(depot_pos, list) and len(depot_pos) == 3 and isinstance(depot_pos[2], int | float):
            self.depot_z = float(depot_pos[2])

    def _place_tasks(self, tasks: object) -> None:
        """Each geographic task position in local metres, the given one kept as ``geo``."""
        if isinstance(tasks, list):
            for i, t in enumerate(tasks):
                if isinstance(t, dict) and is_geo(t.get("position")):
                    given = t["position"]
                    local = self.point3(f"tasks[{i}].position", given)
                    if local is not None:
                        t["geo"] = given
                        t["position"] = local

    def _derive_origin(self, depot_pos: object) -> None:
        if not is_geo(depot_pos):
            where = "the depot is in local metres, so the geographic positions cannot be placed" if (
                has_geographic(self.data)) else "local metres mean nothing without it"
            self.error("origin", "missing",
                       f"a mission must say where on Earth it is: give origin {{lat, lon, alt}} or the depot as "
                       f"{{lat, lon, alt, alt_ref}} ({where})")
            return
        assert isinstance(depot_pos, dict)
        ll = self.latlon("depot.position", depot_pos, {"lat", "lon", "alt", "alt_ref"})
        az = self.altitude("depot.position", depot_pos, depot=True)
        if ll is None or az is None:
            return
        alt, ref = az
        if ref == "agl":
            self.error("origin", "missing",
                       "the depot's altitude is above ground, and without an origin nothing says where the "
                       "ground is: give origin (its alt is the ground's AMSL altitude) or the depot's AMSL altitude")
            return
        ground_alt = alt
        self.data["origin"] = {"lat": ll[0], "lon": ll[1], "alt": ground_alt}
        self.frame = GeoFrame(ll[0], ll[1], ground_alt)
        self.issues.append(Issue("origin", "derived", f"origin derived from the depot ({ll[0]:.7f}, {ll[1]:.7f}, "
                                 f"{ground_alt:g} m AMSL)", "warning"))

    def _obstacle(self, path: str, o: dict[str, Any]) -> None:
        for key in ("min", "max"):
            if is_geo(o.get(key)):
                local = self.point3(f"{path}.{key}", o[key])
                if local is not None:
                    o[key] = local
        if is_geo(o.get("center")):
            local2 = self.point2(f"{path}.center", o["center"])
            if local2 is not None:
                o["center"] = local2
        for key, conv in (("polygon", self.point2), ("vertices", self.point3)):
            seq = o.get(key)
            if isinstance(seq, list):
                for j, v in enumerate(seq):
                    if is_geo(v):
                        local = conv(f"{path}.{key}[{j}]", v)
                        if local is not None:
                            seq[j] = local

    def _mixed(self) -> None:
        if not self.refs:
            return
        first_path, first = self.refs[0]
        for path, ref in self.refs[1:]:
            if ref != first:
                self.error(f"{path}.alt_ref", "mixed_altitude_reference",
                           f"alt_ref {ref!r} differs from {first!r} of {first_path}: the tasks of one mission "
                           "share one altitude reference (the depot and obstacles may differ)")
                return


def _terrain(data: dict[str, Any], issues: list[Issue]) -> tuple[Any, Ground | None]:
    """The mission's heightfield (None: flat ground) and its ground function, or issues."""
    terrain = data.get("terrain")
    if not isinstance(terrain, dict) or terrain.get("kind") != "dem":
        return None, None
    from pydantic import ValidationError

    from planner.model import TerrainGrid
    from planner.world.terrain import Heightfield

    grid = terrain.get("grid")
    if grid is None:
        issues.append(Issue("terrain.grid", "missing", "the DEM has not been read: gcs validate / plan / import read "
                            "terrain.path (a GeoTIFF) into terrain.grid; the service does not read files"))
        return None, None
    try:
        hf = Heightfield.from_grid(TerrainGrid.model_validate(grid))
    except ValidationError as exc:
        issues.append(Issue("terrain.grid", "invalid_value", str(exc.errors()[0]["msg"])))
        return None, None
    return hf, hf.ground


def _terrain_checks(data: dict[str, Any], hf: Any, issues: list[Issue]) -> None:
    """The DEM covers the flight region; depot and tasks are not below the ground; the staircase added."""
    from planner.world.terrain import FarField, terrain_layers

    bounds = data.get("bounds")
    try:
        lo, hi = bounds["min"], bounds["max"]  # type: ignore[index]
        covered = hf.covers(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    except (TypeError, KeyError, IndexError, ValueError):
        return  # the schema check reports the bounds
    if not covered:
        issues.append(Issue("terrain.path", "not_covering",
                            f"the DEM covers x {hf.x0:.1f}..{hf.x1:.1f}, y {hf.y0:.1f}..{hf.y1:.1f} m, not the "
                            f"mission's bounds x {lo[0]}..{hi[0]}, y {lo[1]}..{hi[1]} m"))
        return
    points: list[tuple[str, Any]] = []
    depot = data.get("depot")
    if isinstance(depot, dict) and isinstance(depot.get("position"), list):
        points.append(("depot.position", depot["position"]))
    for i, t in enumerate(data.get("tasks") or []):
        if isinstance(t, dict) and isinstance(t.get("position"), list):
            points.append((f"tasks[{i}].position", t["position"]))
    _below_terrain(hf, points, issues)
    obstacles = data.get("obstacles")
    obstacles = obstacles if isinstance(obstacles, list) else []
    if any(isinstance(o, dict) and str(o.get("id", "")).startswith("terrain:") for o in obstacles):
        return  # already added (a resolved mission read again)
    terrain = data["terrain"]
    margin = data.get("safety_margin", 5.0)
    margin = float(margin) if isinstance(margin, int | float) else 5.0
    pad = None
    if points and points[0][0] == "depot.position":
        radius = terrain.get("pad_radius") or margin + 2.0
        pad = (float(points[0][1][0]), float(points[0][1][1]), float(radius))
    nodes = [[float(v) for v in p[:2]] for _, p in points]
    far = FarField.around(nodes) if nodes and COARSE_FAR_FIELD else None
    outline = hf.spacing * OUTLINE_CELLS
    data["obstacles"] = [*obstacles, *terrain_layers(hf, float(terrain.get("step", 2.0)), pad, margin, far, outline)]


def _below_terrain(hf: Any, points: list[tuple[str, Any]], issues: list[Issue]) -> None:
    """A ``below_terrain`` issue for each (path, [x, y, z]) point under the DEM's ground."""
    for path, p in points:
        try:
            x, y, z = (float(v) for v in p)
        except (TypeError, ValueError):
            continue
        g = float(hf.ground(x, y))
        if math.isfinite(g) and z < g - 1e-6:
            issues.append(Issue(path, "below_terrain", f"position {p} is {g - z:.2f} m below the ground "
                                f"(ground at z = {g:.2f} m)"))


def _copy_for_resolving(data: dict[str, Any]) -> dict[str, Any]:
    """A copy of exactly what resolving changes (depot, tasks, obstacles and their coordinate lists);
    the rest, a GeoJSON block of thousands of features included, is shared read-only."""
    out = dict(data)
    if isinstance(out.get("depot"), dict):
        out["depot"] = dict(out["depot"])
    for key in ("tasks", "obstacles"):
        items = out.get(key)
        if isinstance(items, list):
            copied = []
            for item in items:
                if isinstance(item, dict):
                    item = {k: list(v) if isinstance(v, list) else v for k, v in item.items()}
                copied.append(item)
            out[key] = copied
    if isinstance(out.get("terrain"), dict):
        out["terrain"] = dict(out["terrain"])
    return out


def resolve(data: dict[str, Any], ground: Ground | None = None) -> tuple[dict[str, Any], list[Issue]]:
    """A copy of the decoded mission with every geographic position in local metres, and the issues.

    A mission without ``origin`` gets the depot's position as origin when the depot is geographic
    with an AMSL altitude; otherwise ``origin`` is reported missing. A GeoJSON block is turned into
    obstacles by ``planner.geojson`` (called from here, so both forms resolve in one place).
    """
    out = _copy_for_resolving(data)
    terrain_issues: list[Issue] = []
    hf, dem_ground = _terrain(out, terrain_issues)
    resolver = _Resolver(out, ground or dem_ground)
    resolved = resolver.run()
    issues = [*terrain_issues, *resolver.issues]
    if hf is not None and not any(i.severity == "error" for i in issues):
        _terrain_checks(resolved, hf, issues)
    if resolved.get("geojson") is not None and resolver.frame is not None:
        from planner.geojson import GeoJsonSettings, obstacles_from_geojson

        settings_raw = resolved.get("geojson_settings") or {}
        settings = GeoJsonSettings.model_validate(settings_raw) if isinstance(settings_raw, dict) else GeoJsonSettings()
        obstacles, gj_issues = obstacles_from_geojson(resolved["geojson"], resolver.frame, settings, path="geojson",
                                                      ground=hf)
        issues += gj_issues
        if not any(i.severity == "error" for i in gj_issues):
            existing = resolved.get("obstacles")
            resolved["obstacles"] = [*(existing if isinstance(existing, list) else []), *obstacles]
            resolved["geojson"] = None
    return resolved, issues
