"""Rasterize classified OSM features into the 3-channel semantic canvas.

Raster convention (docs/ARCHITECTURE.md, Conventions): north-up, ``resolution`` metres per pixel
(0.5 by default), pixel centres at integer (u, v), u east (columns), v south (rows).
A pixel (u, v) has its centre at world ``(x0 + u * res, y0 - v * res)``.

Channels: 0 = areas (filled polygons, holes cut out), 1 = ways (1 px lines; buildings
also draw their rings as building_outline), 2 = nodes (1 px dots). Within a channel the
first class in list order wins: classes are drawn from last to first.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.geo import LocalFrame
from rho_track.osm.classes import AREAS, NODES, WAYS, class_value
from rho_track.osm.parse import OsmData

DEFAULT_RESOLUTION_M = 0.5
_SHIFT = 4  # cv2 sub-pixel bits: coordinates are drawn with 1/16 px precision
_SCALE = float(1 << _SHIFT)


@dataclass(frozen=True)
class RasterGrid:
    """Geometry of a north-up raster: world coordinates of pixel (0, 0)'s centre."""

    x0: float
    y0: float
    resolution: float
    width: int
    height: int

    def world_to_pixel(self, xy: ArrayLike) -> NDArray[np.float64]:
        """World ``[..., 2] (x, y)`` -> continuous pixel ``[..., 2] (u, v)``."""
        p = np.asarray(xy, np.float64)
        return np.stack(
            [(p[..., 0] - self.x0) / self.resolution, (self.y0 - p[..., 1]) / self.resolution],
            axis=-1,
        )

    def pixel_to_world(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Continuous pixel ``[..., 2] (u, v)`` -> world ``[..., 2] (x, y)``."""
        q = np.asarray(uv, np.float64)
        return np.stack(
            [self.x0 + q[..., 0] * self.resolution, self.y0 - q[..., 1] * self.resolution],
            axis=-1,
        )

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether world points fall on a pixel of this raster."""
        uv = self.world_to_pixel(xy)
        return (
            (uv[..., 0] >= -0.5)
            & (uv[..., 0] < self.width - 0.5)
            & (uv[..., 1] >= -0.5)
            & (uv[..., 1] < self.height - 0.5)
        )

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World bounds of the pixel area: (x_min, y_min, x_max, y_max)."""
        h = 0.5 * self.resolution
        return (
            self.x0 - h,
            self.y0 - (self.height - 1) * self.resolution - h,
            self.x0 + (self.width - 1) * self.resolution + h,
            self.y0 + h,
        )


def grid_for_bounds(
    xy_min: ArrayLike, xy_max: ArrayLike, resolution: float = DEFAULT_RESOLUTION_M
) -> RasterGrid:
    """The smallest grid on the world lattice (multiples of ``resolution``) covering a box."""
    lo = np.asarray(xy_min, np.float64)
    hi = np.asarray(xy_max, np.float64)
    x0 = float(np.floor(lo[0] / resolution) * resolution)
    y0 = float(np.ceil(hi[1] / resolution) * resolution)
    w = int(np.ceil((hi[0] - x0) / resolution)) + 1
    h = int(np.ceil((y0 - lo[1]) / resolution)) + 1
    return RasterGrid(x0, y0, resolution, w, h)


def _to_cv(grid: RasterGrid, frame: LocalFrame, lonlat: NDArray[np.float64]) -> NDArray[np.int32]:
    uv = grid.world_to_pixel(frame.to_enu_xy(lonlat[:, 1], lonlat[:, 0]))
    return np.round(uv * _SCALE).astype(np.int32)


def rasterize(data: OsmData, frame: LocalFrame, grid: RasterGrid) -> NDArray[np.uint8]:
    """Draw all features of ``data`` (projected with ``frame``) onto a ``[3, H, W]`` canvas."""
    canvas = np.zeros((3, grid.height, grid.width), np.uint8)
    areas, ways, nodes = canvas[0], canvas[1], canvas[2]  # views, drawn in place

    by_area: dict[str, list[list[NDArray[np.int32]]]] = {c: [] for c in AREAS}
    outlines: list[NDArray[np.int32]] = []
    for a in data.areas:
        for poly in a.polygons:
            rings = [_to_cv(grid, frame, poly.exterior)]
            rings += [_to_cv(grid, frame, h) for h in poly.holes]
            by_area[a.cls].append(rings)
            if a.cls == "building":
                outlines.extend(rings)
    for cls in reversed(AREAS):
        value = class_value(0, cls)
        for rings in by_area[cls]:
            cv2.fillPoly(areas, rings, value, lineType=cv2.LINE_8, shift=_SHIFT)

    by_way: dict[str, list[NDArray[np.int32]]] = {c: [] for c in WAYS}
    by_way["building_outline"] = outlines
    for ln in data.lines:
        by_way[ln.cls].append(_to_cv(grid, frame, ln.lonlat))
    for cls in reversed(WAYS):
        if by_way[cls]:
            closed = cls == "building_outline"
            cv2.polylines(ways, by_way[cls], closed, class_value(1, cls), 1, cv2.LINE_8, _SHIFT)

    if data.points:
        lonlat = np.stack([p.lonlat for p in data.points])
        uv = np.round(grid.world_to_pixel(frame.to_enu_xy(lonlat[:, 1], lonlat[:, 0])))
        values = np.array([class_value(2, p.cls) for p in data.points], np.uint8)
        u, v = uv[:, 0].astype(np.int64), uv[:, 1].astype(np.int64)
        inside = (u >= 0) & (u < grid.width) & (v >= 0) & (v < grid.height)
        # first class in list order (lowest value) wins where several dots share a pixel
        key = np.where(nodes == 0, 255, nodes).astype(np.uint8)
        np.minimum.at(key, (v[inside], u[inside]), values[inside])
        nodes[:] = np.where(key == 255, 0, key)
    assert len(NODES) < 255
    return canvas
