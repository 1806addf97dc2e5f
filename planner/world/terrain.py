"""Terrain: a DEM sampled on the mission's local frame, and the ground as obstacles.

``Heightfield`` is the DEM on a regular local grid (node heights in local z, i.e. metres AMSL
minus ``origin.alt``), interpolated bilinearly between nodes (so a cell's highest point is one of
its corners). The ground enters the world as a staircase of stacked prisms: layer k covers every
cell whose highest corner rises above ``base + k * step`` and reaches that height, so the
staircase contains the interpolated surface and exceeds it by less than ``step``; clearance from
the staircase >= margin therefore proves clearance from the ground >= margin, with the exact
prism queries and certification every obstacle has. A take-off pad of ``pad_radius`` around the
depot is cut out of the layers above the depot's ground minus the margin: the vehicle takes off
and lands vertically there, as over flat ground.

Pure: the GeoTIFF is read by ``gcs.terrain``, which fills ``Terrain.grid``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon
from shapely.geometry.base import BaseGeometry

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Heightfield:
    """Ground heights (local z) at nodes (x0 + i * spacing, y0 + j * spacing): ``heights[j, i]``."""

    x0: float
    y0: float
    spacing: float
    heights: FloatArray
    upper: FloatArray | None = None  # (ny - 1, nx - 1) upper bounds of the source DEM per cell, if known

    @classmethod
    def from_grid(cls, grid: Any) -> Heightfield:
        upper = None if grid.cell_max is None else np.asarray(grid.cell_max, dtype=np.float64)
        return cls(float(grid.x0), float(grid.y0), float(grid.spacing), np.asarray(grid.heights, dtype=np.float64),
                   upper)

    @property
    def x1(self) -> float:
        return float(self.x0 + (self.heights.shape[1] - 1) * self.spacing)

    @property
    def y1(self) -> float:
        return float(self.y0 + (self.heights.shape[0] - 1) * self.spacing)

    def covers(self, x_min: float, y_min: float, x_max: float, y_max: float) -> bool:
        eps = 1e-6
        return (self.x0 <= x_min + eps and self.y0 <= y_min + eps and self.x1 >= x_max - eps
                and self.y1 >= y_max - eps)

    def ground(self, x: Any, y: Any) -> FloatArray:
        """Bilinear ground height at local (x, y); NaN outside the grid."""
        xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        ny, nx = self.heights.shape
        u = (xa - self.x0) / self.spacing
        v = (ya - self.y0) / self.spacing
        inside = (u >= -1e-9) & (u <= nx - 1 + 1e-9) & (v >= -1e-9) & (v <= ny - 1 + 1e-9)
        i = np.clip(np.floor(u), 0, nx - 2).astype(np.int64)
        j = np.clip(np.floor(v), 0, ny - 2).astype(np.int64)
        fu, fv = np.clip(u - i, 0.0, 1.0), np.clip(v - j, 0.0, 1.0)
        h = self.heights
        z = (h[j, i] * (1 - fu) * (1 - fv) + h[j, i + 1] * fu * (1 - fv) + h[j + 1, i] * (1 - fu) * fv
             + h[j + 1, i + 1] * fu * fv)
        out: FloatArray = np.where(inside, z, np.nan)
        return out

    def cell_max(self) -> FloatArray:
        """(ny - 1, nx - 1): the highest point of each cell (a corner, for bilinear interpolation), and at
        least the source DEM's bound over the cell where the reader gave one."""
        h = self.heights
        out: FloatArray = np.maximum(np.maximum(h[:-1, :-1], h[:-1, 1:]), np.maximum(h[1:, :-1], h[1:, 1:]))
        if self.upper is not None:
            out = np.maximum(out, self.upper)  # the source DEM's own surface, which the grid resamples
        return out


    def range_under(self, x_min: float, y_min: float, x_max: float, y_max: float) -> tuple[float, float] | None:
        """(lowest, highest) ground over the cells meeting a box: a lower bound of the surface there (its
        lowest cell corner) and an upper bound (``cell_max``); the box is clipped to the grid, None outside it."""
        ny, nx = self.heights.shape
        i0 = max(0, math.floor((x_min - self.x0) / self.spacing))
        j0 = max(0, math.floor((y_min - self.y0) / self.spacing))
        i1 = min(nx - 1, math.ceil((x_max - self.x0) / self.spacing))
        j1 = min(ny - 1, math.ceil((y_max - self.y0) / self.spacing))
        if i1 <= i0 or j1 <= j0:
            return None
        top = self._cell_max_cached()[j0:j1, i0:i1]
        return float(self.heights[j0:j1 + 1, i0:i1 + 1].min()), float(top.max())

    def _cell_max_cached(self) -> FloatArray:
        cached: FloatArray | None = self.__dict__.get("_cell_max")
        if cached is None:
            cached = self.cell_max()
            object.__setattr__(self, "_cell_max", cached)
        return cached


NEAR_DISTANCE = 60.0  # metres around the hull of the depot and tasks where the staircase keeps full detail


@dataclass(frozen=True)
class FarField:
    """Where the staircase may be coarse: cells whose centre is outside ``near`` (the mission's nodes'
    hull grown by a distance) take the highest level of their ``block`` x ``block`` block, rounded up to
    ``step_factor`` steps. Still a superset of the ground (a block's maximum bounds each of its cells),
    with far fewer outline corners, so the roadmap and clearance queries shrink where no route needs detail."""

    near: Any  # a shapely geometry in local metres
    block: int = 4
    step_factor: int = 2

    @classmethod
    def around(cls, points: Any, distance: float = NEAR_DISTANCE, block: int = 4, step_factor: int = 2) -> FarField:
        """Full detail within ``distance`` of the convex hull of ``points`` ((n, 2+) local metres)."""
        xy = np.asarray(points, dtype=np.float64)[:, :2]
        return cls(shapely.MultiPoint(xy).convex_hull.buffer(distance), block, step_factor)


def staircase_levels(hf: Heightfield, step: float, far: FarField | None = None) -> tuple[FloatArray, float]:
    """Each cell's staircase height (a multiple of ``step`` above ``base``, >= the cell's ground bound), and base."""
    top = hf.cell_max()
    base = float(np.floor(hf.heights.min())) - step
    levels: FloatArray = base + step * np.ceil((top - base) / step)
    if far is None or (far.block <= 1 and far.step_factor <= 1):
        return levels, base
    ny, nx = top.shape
    b = max(1, far.block)
    py, px = -ny % b, -nx % b
    padded = np.pad(top, ((0, py), (0, px)), mode="edge")
    block_max = padded.reshape((ny + py) // b, b, (nx + px) // b, b).max(axis=(1, 3))
    block_max = np.repeat(np.repeat(block_max, b, axis=0), b, axis=1)[:ny, :nx]
    coarse = step * max(1, far.step_factor)
    far_levels = base + coarse * np.ceil((block_max - base) / coarse)
    cx = hf.x0 + (np.arange(nx) + 0.5) * hf.spacing
    cy = hf.y0 + (np.arange(ny) + 0.5) * hf.spacing
    gx, gy = np.meshgrid(cx, cy)
    is_far = ~shapely.contains_xy(far.near, gx, gy)
    out: FloatArray = np.where(is_far, np.maximum(levels, far_levels), levels)
    return out, base


def _outer_outline(region: Any, d: float) -> Any:
    """A simpler polygon containing ``region``: grown by ``d``, then Douglas-Peucker within ``d``; kept only if
    shapely confirms it contains the region (else the exact region), so the staircase stays a superset."""
    simple = shapely.simplify(region.buffer(d, join_style="mitre", mitre_limit=2.0), d, preserve_topology=True)
    if simple.is_valid and simple.contains(region) and shapely.get_num_coordinates(simple) < \
            shapely.get_num_coordinates(region):
        return simple
    return region


def terrain_layers(
    hf: Heightfield, step: float, pad: tuple[float, float, float] | None, margin: float, far: FarField | None = None,
    outline: float = 0.0,
) -> list[dict[str, Any]]:
    """The staircase of prisms (mission obstacle dicts, ids ``terrain:k.j``) containing the ground.

    ``pad`` is (x, y, radius) around the depot; the layers above ``ground(depot) - margin`` get a
    hole of that radius. ``far``: where the staircase may be coarser (``FarField``). ``outline`` > 0:
    each layer's outline is simplified outwards within that many metres (``_outer_outline``).
    """
    levels, base = staircase_levels(hf, step, far)
    n_layers = round((float(levels.max()) - base) / step)
    pad_disc: Polygon | None = None
    pad_floor = math.inf
    if pad is not None:
        x, y, r = pad
        pad_disc = Point(x, y).buffer(r, quad_segs=16)
        pad_floor = float(hf.ground(x, y)) - margin
    out: list[dict[str, Any]] = []
    for k in range(1, n_layers + 1):
        z_top = base + k * step
        region = _layer_region(hf, levels, z_top, outline)
        if region is None:
            continue
        if pad_disc is not None and z_top > pad_floor:
            region = region.difference(pad_disc)
        for j, piece in enumerate(_simple_pieces(region)):
            ring = np.asarray(shapely.simplify(piece, 0.0).exterior.coords)[:-1]
            # Stacked slabs: slab k sits on slab k - 1, which covers a superset, so their union is the
            # staircase (and no slab reaches far underground, where roadmap corners would be wasted).
            out.append({"kind": "prism", "id": f"terrain:{k}.{j}",
                        "polygon": [[float(a), float(b)] for a, b in ring],
                        "z_min": z_top - step - (step if k == 1 else 0.0), "z_max": z_top})
    return out


def _layer_region(hf: Heightfield, levels: NDArray[np.float64], z_top: float, outline: float) -> BaseGeometry | None:
    """The ground's plan at height ``z_top``: the union of the cells at or above it (None: no cell)."""
    cells = np.argwhere(levels >= z_top - 1e-9)
    if len(cells) == 0:
        return None
    boxes = shapely.box(hf.x0 + cells[:, 1] * hf.spacing, hf.y0 + cells[:, 0] * hf.spacing,
                        hf.x0 + (cells[:, 1] + 1) * hf.spacing, hf.y0 + (cells[:, 0] + 1) * hf.spacing)
    region = shapely.simplify(shapely.union_all(boxes), 0.0)  # drops collinear stair vertices only
    return _outer_outline(region, outline) if outline > 0 else region


def _simple_pieces(region: BaseGeometry) -> list[Polygon]:
    """A layer's polygons, each cut into pieces without holes (prisms have none), slivers dropped."""
    from planner.geojson import _without_holes

    pieces: list[Polygon] = []
    for part in shapely.get_parts(region):
        if isinstance(part, Polygon) and part.area > 1e-6:
            pieces.extend(p for p in _without_holes(part) if p.area > 1e-6)
    return pieces
