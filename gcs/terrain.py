"""Reading a mission's DEM (GeoTIFF, rasterio) into ``terrain.grid`` on the mission's local frame.

The edge where the file is read, so the planner stays pure: the DEM is sampled bilinearly at the
nodes of a local grid over the mission's bounds (one cell outside them), spaced at half the DEM's
pixel (at least 1 m), converting each node local -> WGS84 (``planner.geo``) -> the raster's CRS.
A mission whose depot is given above ground (``agl``) and that has no origin gets the depot's
ground as origin here. Problems come back as (JSON path, kind, message), never as tracebacks.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.jsontypes import JsonObject
from planner.geo import GeoFrame, Issue, is_geo

if TYPE_CHECKING:
    from affine import Affine  # rasterio's transforms (a typed dependency of rasterio)

    from planner.validation import Limits, ValidationReport

FloatArray = NDArray[np.float64]
Band = np.ma.MaskedArray[Any, np.dtype[np.float64]]  # Any: numpy's shape parameter (a 2D raster band)
Warp = Callable[..., tuple[list[float], list[float]]]  # rasterio.warp.transform(src_crs, dst_crs, xs, ys)


@dataclass(frozen=True)
class _Dem:
    """One GeoTIFF's first band, read: heights (masked where no data), pixel transform, CRS, pixel size."""

    file: Path
    band: Band
    affine: Affine
    crs: Any  # Any: a rasterio CRS (rasterio is untyped), passed back to rasterio only
    res: tuple[float, float]
    warp: Warp

    def sample(self, lon: ArrayLike, lat: ArrayLike) -> FloatArray:
        """Bilinear heights (AMSL, NaN where no data) at WGS84 positions."""
        xs, ys = self.warp("EPSG:4326", self.crs, np.ravel(lon).tolist(), np.ravel(lat).tolist())
        col, row = pixel_of(self.affine, np.asarray(xs), np.asarray(ys))
        return _bilinear(self.band, row - 0.5, col - 0.5)


def load_terrain(data: JsonObject, base_dir: Path | None = None) -> tuple[JsonObject, list[Issue]]:
    """The mission with ``terrain.grid`` filled from ``terrain.path``; unchanged without a DEM to read."""
    terrain = data.get("terrain")
    if not isinstance(terrain, dict) or terrain.get("kind") != "dem" or terrain.get("grid") is not None:
        return data, []
    path = terrain.get("path")
    if not isinstance(path, str) or not path:
        return data, [Issue("terrain.path", "missing", "a DEM terrain names its GeoTIFF file in terrain.path")]
    file = Path(path)
    if not file.is_absolute() and base_dir is not None:
        file = base_dir / file
    dem = _read_dem(file)
    if isinstance(dem, Issue):
        return data, [dem]
    out = copy.deepcopy(data)
    issues: list[Issue] = []
    origin = _origin(out, dem, issues)
    if isinstance(origin, Issue):
        return data, [origin]
    bounds = out.get("bounds")
    try:
        frame = GeoFrame(float(origin["lat"]), float(origin["lon"]), float(origin["alt"]))  # type: ignore[index]
        lo, hi = bounds["min"], bounds["max"]  # type: ignore[index]
        x_min, y_min, x_max, y_max = float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
    except (TypeError, KeyError, IndexError, ValueError):
        return data, []  # the validator reports the missing origin / bounds
    grid = _grid(dem, frame, (x_min, y_min, x_max, y_max))
    if isinstance(grid, Issue):
        return data, [grid]
    out["terrain"] = {**terrain, "grid": grid}
    return out, issues


def _read_dem(file: Path) -> _Dem | Issue:
    """The DEM read from ``file``, or why it cannot be."""
    import rasterio
    from rasterio.errors import RasterioError
    from rasterio.warp import transform as warp

    try:
        with rasterio.open(file) as ds:
            band: Band = ds.read(1, masked=True).astype(np.float64)
            affine: Affine = ds.transform
            crs: Any = ds.crs  # Any: a rasterio CRS (rasterio is untyped), passed back to rasterio only
            res = (abs(ds.res[0]), abs(ds.res[1]))
    except (RasterioError, OSError) as exc:
        return Issue("terrain.path", "invalid_value", f"cannot read the DEM {file}: {exc}")
    if crs is None:
        return Issue("terrain.path", "invalid_value", f"the DEM {file} has no coordinate reference system")
    return _Dem(file, band, affine, crs, res, warp)


def _origin(out: JsonObject, dem: _Dem, issues: list[Issue]) -> object:
    """The mission's origin: given, or the depot's ground (set in ``out``, reported) for an ``agl`` depot,
    or an ``amsl`` depot's position; an Issue when the DEM does not reach the depot."""
    origin = out.get("origin")
    depot_block = out.get("depot")
    depot = depot_block.get("position") if isinstance(depot_block, dict) else None
    if not isinstance(depot, dict):
        depot = None
    if origin is None and depot is not None and is_geo(depot) and depot.get("alt_ref") == "agl":
        ground = float(dem.sample(float(depot["lon"]), float(depot["lat"]))[0])
        if not math.isfinite(ground):
            return Issue("terrain.path", "not_covering", "the DEM does not cover the depot")
        out["origin"] = {"lat": depot["lat"], "lon": depot["lon"], "alt": ground}
        issues.append(Issue("origin", "derived", f"origin at the depot's ground ({ground:.2f} m AMSL, from the DEM)",
                            "warning"))
        origin = out["origin"]
    if not isinstance(origin, dict) and depot is not None and is_geo(depot) and depot.get("alt_ref") == "amsl":
        origin = {"lat": depot["lat"], "lon": depot["lon"], "alt": depot["alt"]}
    return origin


def _grid(dem: _Dem, frame: GeoFrame, bounds: tuple[float, float, float, float]) -> JsonObject | Issue:
    """``terrain.grid``: the DEM resampled at half a pixel over the bounds (one cell outside), with each
    cell's upper bound; an Issue where the DEM has no data."""
    x_min, y_min, x_max, y_max = bounds
    res_x, res_y = dem.res
    if dem.crs.is_geographic:
        metres = min(res_x * 111_320.0 * math.cos(math.radians(frame.lat0)), res_y * 110_574.0)
    else:
        metres = min(res_x, res_y)
    spacing = max(1.0, float(metres) / 2.0)  # half a pixel: the resampled surface stays close to the DEM's
    nx = max(2, math.ceil((x_max - x_min) / spacing) + 3)
    ny = max(2, math.ceil((y_max - y_min) / spacing) + 3)
    x0, y0 = x_min - spacing, y_min - spacing
    gx, gy = np.meshgrid(x0 + spacing * np.arange(nx), y0 + spacing * np.arange(ny))
    g = frame.to_geodetic(np.stack([gx, gy, np.zeros_like(gx)], axis=-1).reshape(-1, 3))
    z = dem.sample(g[:, 1], g[:, 0]).reshape(ny, nx)
    if not np.all(np.isfinite(z)):
        bad = np.argwhere(~np.isfinite(z))[0]
        where = g.reshape(ny, nx, 3)[bad[0], bad[1]]
        return Issue("terrain.path", "not_covering",
                     f"the DEM {dem.file.name} does not cover the mission's bounds (no data at "
                     f"{where[0]:.6f}, {where[1]:.6f}, local x {gx[bad[0], bad[1]]:.0f} y "
                     f"{gy[bad[0], bad[1]]:.0f} m)")
    cell_max = _cell_maxima(dem.band, dem.affine, dem.crs, frame, x0, y0, spacing, nx, ny, dem.warp)
    if not np.all(np.isfinite(cell_max)):
        return Issue("terrain.path", "not_covering",
                     f"the DEM {dem.file.name} has no data next to the mission's bounds")
    return {"x0": x0, "y0": y0, "spacing": spacing, "heights": np.round(z - frame.alt0, 3).tolist(),
            "cell_max": np.round(np.ceil((cell_max - frame.alt0) * 1000) / 1000, 3).tolist()}


def _cell_maxima(band: Band, affine: Affine,
                 crs: Any,  # Any: a rasterio CRS (rasterio is untyped)
                 frame: GeoFrame, x0: float, y0: float, spacing: float, nx: int, ny: int, warp: Warp) -> FloatArray:
    """(ny - 1, nx - 1): per local cell, an upper bound of the DEM's surface over it.

    The raster's bilinear surface over one patch (the quad between four neighbouring pixel centres)
    never exceeds the patch's highest corner, so each cell takes the highest corner of every patch
    whose bounding box (on the local frame) meets the cell.
    """
    import shapely

    data = np.ma.filled(band, np.nan)
    h, w = data.shape
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    xs = affine.a * cols + affine.b * rows + affine.c
    ys = affine.d * cols + affine.e * rows + affine.f
    lon, lat = warp(crs, "EPSG:4326", xs.ravel().tolist(), ys.ravel().tolist())
    local = frame.to_local(np.asarray(lat), np.asarray(lon), np.full(len(lat), frame.alt0)).reshape(h, w, 3)
    px, py = local[..., 0], local[..., 1]
    corners_x = np.stack([px[:-1, :-1], px[:-1, 1:], px[1:, :-1], px[1:, 1:]])
    corners_y = np.stack([py[:-1, :-1], py[:-1, 1:], py[1:, :-1], py[1:, 1:]])
    top = np.max(np.stack([data[:-1, :-1], data[:-1, 1:], data[1:, :-1], data[1:, 1:]]), axis=0)
    lo_x, hi_x = corners_x.min(axis=0).ravel(), corners_x.max(axis=0).ravel()
    lo_y, hi_y = corners_y.min(axis=0).ravel(), corners_y.max(axis=0).ravel()
    x1, y1 = x0 + spacing * (nx - 1), y0 + spacing * (ny - 1)
    near = (hi_x >= x0) & (lo_x <= x1) & (hi_y >= y0) & (lo_y <= y1)
    tree = shapely.STRtree(shapely.box(lo_x[near], lo_y[near], hi_x[near], hi_y[near]))
    top_near = top.ravel()[near]
    ci, cj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    cells = shapely.box(x0 + spacing * ci.ravel(), y0 + spacing * cj.ravel(), x0 + spacing * (ci.ravel() + 1),
                        y0 + spacing * (cj.ravel() + 1))
    cell_idx, patch_idx = tree.query(cells, predicate="intersects")
    out = np.full(len(cells), -np.inf)
    np.maximum.at(out, cell_idx, top_near[patch_idx])  # NaN (no data) propagates: refused by the caller
    return out.reshape(ny - 1, nx - 1)


def pixel_of(affine: Affine, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Fractional (column, row) of CRS coordinates under a raster's affine transform."""
    inv = ~affine
    return inv.a * x + inv.b * y + inv.c, inv.d * x + inv.e * y + inv.f


def _bilinear(band: Band, row: FloatArray, col: FloatArray) -> FloatArray:
    """Bilinear interpolation of a masked band at fractional pixel-centre coordinates; NaN outside / no data."""
    data = np.ma.filled(band, np.nan)
    h, w = data.shape
    inside = (row >= -0.5) & (row <= h - 0.5) & (col >= -0.5) & (col <= w - 0.5)
    r = np.clip(row, 0.0, h - 1.0)
    c = np.clip(col, 0.0, w - 1.0)
    r0 = np.clip(np.floor(r).astype(np.int64), 0, max(h - 2, 0))
    c0 = np.clip(np.floor(c).astype(np.int64), 0, max(w - 2, 0))
    fr, fc = r - r0, c - c0
    r1, c1 = np.minimum(r0 + 1, h - 1), np.minimum(c0 + 1, w - 1)
    v = (data[r0, c0] * (1 - fr) * (1 - fc) + data[r0, c1] * (1 - fr) * fc + data[r1, c0] * fr * (1 - fc)
         + data[r1, c1] * fr * fc)
    return np.where(inside, v, np.nan)


def parse_mission_file(text: bytes, path: Path | None, limits: Limits | None = None) -> ValidationReport:
    """``parse_mission_text`` with the mission's DEM read first (relative to the mission's folder)."""
    import json

    from planner.validation import Problem, ValidationReport, parse_mission_text, validate_mission

    first = parse_mission_text(text, limits)
    if first.ok or not any(p.path == "terrain.grid" and p.kind == "missing" for p in first.problems):
        return first
    data = json.loads(text)
    base_dir = path.parent if path is not None and str(path) != "-" else Path.cwd()
    loaded, issues = load_terrain(data, base_dir)
    if any(i.severity == "error" for i in issues):
        return ValidationReport(None, [Problem(i.path, i.kind, i.message, i.severity) for i in issues])
    report = validate_mission(loaded, limits)
    report.problems[:0] = [Problem(i.path, i.kind, i.message, i.severity) for i in issues]
    report.resolved = loaded
    return report
