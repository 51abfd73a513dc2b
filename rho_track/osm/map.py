"""A rasterized OSM map in a local ENU frame, and fast tile queries around any (x, y).

``load_map(path)`` parses an extract once, rasterizes the whole of it into one canvas
(0.5 m/px), and serves square tiles by slicing that canvas (zero padding outside it).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.errors import MapError, TileError
from rho_track.geo import LocalFrame
from rho_track.osm.parse import OsmData, parse_osm
from rho_track.osm.raster import DEFAULT_RESOLUTION_M, RasterGrid, grid_for_bounds, rasterize

DEFAULT_MAP = "helsinki"
MARGIN_M = 0.0  # the canvas covers exactly the extract's node bounding box


def bundled_maps_dir() -> Path:
    """Folder of the OSM extracts shipped in the package (ODbL, see SOURCES.md there)."""
    return Path(str(resources.files("rho_track") / "data" / "maps"))


def bundled_maps() -> dict[str, Path]:
    """Bundled extracts by short name (file name up to the first dot)."""
    d = bundled_maps_dir()
    return {p.name.split(".")[0]: p for p in sorted(d.iterdir()) if ".osm" in p.name}


def resolve_map(path_or_name: str | os.PathLike[str]) -> Path:
    """A path to an OSM file; a bare bundled name such as ``helsinki`` also works."""
    p = Path(path_or_name)
    if p.exists():
        return p
    maps = bundled_maps()
    if str(path_or_name) in maps:
        return maps[str(path_or_name)]
    raise MapError(f"{p}: no such file (bundled maps: {', '.join(maps)})")


def cut_tile(
    canvas: NDArray[np.uint8], grid: RasterGrid, x: float, y: float, half_size_m: float
) -> tuple[NDArray[np.uint8], RasterGrid]:
    """The square ``[C, N, N]`` crop (N = 2 half_size / resolution) of a canvas centred on
    its pixel nearest (x, y), zero outside the canvas, and the crop's own grid."""
    g = grid
    n = round(2.0 * half_size_m / g.resolution)
    uc = round((x - g.x0) / g.resolution)
    vc = round((g.y0 - y) / g.resolution)
    u0, v0 = uc - n // 2, vc - n // 2
    out = np.zeros((canvas.shape[0], n, n), canvas.dtype)
    su0, sv0 = max(u0, 0), max(v0, 0)
    su1, sv1 = min(u0 + n, g.width), min(v0 + n, g.height)
    if su1 > su0 and sv1 > sv0:
        out[:, sv0 - v0 : sv1 - v0, su0 - u0 : su1 - u0] = canvas[:, sv0:sv1, su0:su1]
    return out, RasterGrid(g.x0 + u0 * g.resolution, g.y0 - v0 * g.resolution, g.resolution, n, n)


@dataclass(frozen=True)
class Tile:
    """A square crop of the canvas. ``grid`` places its pixel (0, 0) in the world."""

    raster: NDArray[np.uint8]  # [3, N, N]
    grid: RasterGrid
    center_xy: tuple[float, float]  # the requested centre (world metres)

    @property
    def size(self) -> int:
        return self.grid.width


MAX_TILE_PX = 16384  # a tile's side at most (3 x 16384^2 bytes = 768 MiB)


@dataclass
class OsmMap:
    """An extract rasterized in its ENU frame."""

    path: Path
    frame: LocalFrame
    grid: RasterGrid
    canvas: NDArray[np.uint8]  # [3, H, W]
    data: OsmData

    def to_xy(self, lonlat: ArrayLike) -> NDArray[np.float64]:
        """``[..., 2] (lon, lat)`` -> this map's ENU ``[..., 2] (x, y)``."""
        q = np.asarray(lonlat, np.float64)
        return self.frame.to_enu_xy(q[..., 1], q[..., 0])

    def tile(self, x: float, y: float, half_size_m: float) -> Tile:
        """The square tile of side ``2 * half_size_m`` centred on the canvas pixel nearest
        (x, y); parts outside the map are zero. Raises TileError if (x, y) is off the map."""
        if not (np.isfinite(x) and np.isfinite(y)):
            raise TileError(f"{self.path}: tile centre ({x}, {y}) is not finite")
        if not half_size_m > 0:
            raise TileError(f"tile half-size must be positive, got {half_size_m}")
        side = 2.0 * half_size_m / self.grid.resolution
        if side > MAX_TILE_PX:
            most = MAX_TILE_PX * self.grid.resolution / 2
            raise TileError(
                f"tile half-size {half_size_m:g} m is a {side:.3g} px square; at most "
                f"{most:g} m ({MAX_TILE_PX} px at {self.grid.resolution} m/px)"
            )
        if not self.grid.contains((x, y)):
            xmin, ymin, xmax, ymax = self.grid.extent
            raise TileError(
                f"{self.path}: tile centre ({x:.1f}, {y:.1f}) m is outside the map "
                f"(x {xmin:.1f}..{xmax:.1f}, y {ymin:.1f}..{ymax:.1f})"
            )
        out, tgrid = cut_tile(self.canvas, self.grid, x, y, half_size_m)
        return Tile(out, tgrid, (float(x), float(y)))


def map_tile(osm: OsmMap, x: float, y: float, half: float, reach_m: float = 0.0) -> Tile | None:
    """The tile, or None when its centre is off the map or it holds no map data. A centre
    off the map by at most ``reach_m`` is moved onto the map (its nearest point, a cell
    inside the edge): a camera at the map's edge, whose GPS fix or filter prediction falls
    just outside it, still gets a tile that holds it (``TileConfig.edge_reach``)."""
    try:
        t = osm.tile(x, y, half)
    except TileError:
        if not reach_m > 0 or not (np.isfinite(x) and np.isfinite(y)):
            return None
        x0, y0, x1, y1 = osm.grid.extent
        r = osm.grid.resolution
        cx, cy = min(max(x, x0 + r), x1 - r), min(max(y, y0 + r), y1 - r)
        if math.hypot(cx - x, cy - y) > reach_m:
            return None
        try:
            t = osm.tile(cx, cy, half)
        except TileError:
            return None
    return t if t.raster.any() else None


def load_map(
    path: str | os.PathLike[str],
    origin: tuple[float, float] | None = None,
    resolution: float = DEFAULT_RESOLUTION_M,
) -> OsmMap:
    """Parse and rasterize an extract. ``origin`` (lat, lon) fixes the ENU frame (a
    sequence log's origin, say); by default the centre of the extract's bounding box."""
    p = resolve_map(path)
    data = parse_osm(p)
    min_lon, min_lat, max_lon, max_lat = data.lonlat_bounds
    if origin is None:
        origin = (0.5 * (min_lat + max_lat), 0.5 * (min_lon + max_lon))
    frame = LocalFrame(float(origin[0]), float(origin[1]))
    corners = frame.to_enu_xy(
        np.array([min_lat, min_lat, max_lat, max_lat]),
        np.array([min_lon, max_lon, min_lon, max_lon]),
    )
    frame.check_extent(corners, f"{p}: map extent")
    grid = grid_for_bounds(corners.min(0) - MARGIN_M, corners.max(0) + MARGIN_M, resolution)
    canvas = rasterize(data, frame, grid)
    return OsmMap(p, frame, grid, canvas, data)
