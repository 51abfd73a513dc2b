"""The 2.5D world the renderer sees: height, base, albedo, material and style rasters.

A world is a north-up raster (``RasterGrid``, 0.25 m per cell by default) in a map's ENU
frame. Each cell holds one column of matter:

- ``height[v, u]``: top of the column in metres above the ground datum (0 = flat ground).
- ``base[v, u]``: for ``CROWN`` cells the bottom of a floating block (a tree crown floats
  on its trunk, so the renderer sees under it); for ``TRUNK`` cells the height where the
  trunk's bark turns into the crown's leaves; 0 elsewhere (solid down to the ground).
- ``albedo[v, u]``: RGB surface colour (baked textures, markings, object colours).
- ``material[v, u]``: one of the ``M_*`` ids below (shading rules, window patterns).
- ``style[v, u]``: building style index into the ``styles`` table (facade, roof, windows).

Drawing primitives work in world metres; ``build_world`` (``osm_world.py``) draws a real
OSM extract with them, and tests draw hand-made worlds.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.osm.raster import RasterGrid, grid_for_bounds

WORLD_RESOLUTION_M = 0.25

# Material ids (uint8). Ground materials first; solid objects after M_BUILDING.
M_BARE = 0  # paved plaza / bare ground
M_ROAD = 1
M_MARKING = 2  # lane lines, zebra stripes
M_SIDEWALK = 3
M_PATH = 4
M_CYCLEWAY = 5
M_GRASS = 6
M_PARK = 7
M_FOREST = 8
M_WATER = 9
M_PARKING = 10
M_PLAYGROUND = 11
M_BUILDING = 12
M_TRUNK = 13
M_CROWN = 14
M_POST = 15
M_FENCE = 16
M_WALL = 17
M_HEDGE = 18
M_CLUTTER = 19
N_MATERIALS = 20
MATERIAL_NAMES: tuple[str, ...] = (
    "bare",
    "road",
    "marking",
    "sidewalk",
    "path",
    "cycleway",
    "grass",
    "park",
    "forest",
    "water",
    "parking",
    "playground",
    "building",
    "trunk",
    "crown",
    "post",
    "fence",
    "wall",
    "hedge",
    "clutter",
)
assert len(MATERIAL_NAMES) == N_MATERIALS
# Surfaces a camera may stand on (trajectories are checked against these).
TRAVERSABLE = (M_BARE, M_ROAD, M_MARKING, M_SIDEWALK, M_PATH, M_CYCLEWAY, M_PARKING)

# Base RGB colours per material (jittered per world, textured by noise).
BASE_COLOURS: NDArray[np.float32] = np.array(
    [
        (150, 146, 138),  # bare
        (78, 80, 84),  # road
        (228, 228, 220),  # marking
        (158, 156, 152),  # sidewalk
        (168, 156, 134),  # path
        (150, 82, 74),  # cycleway (red asphalt, as in Helsinki)
        (96, 140, 66),  # grass
        (86, 128, 62),  # park
        (62, 88, 48),  # forest floor
        (58, 92, 120),  # water
        (110, 110, 112),  # parking
        (176, 150, 112),  # playground sand
        (180, 170, 160),  # building (facades come from styles)
        (92, 70, 52),  # trunk
        (58, 96, 46),  # crown
        (70, 72, 76),  # post
        (120, 96, 70),  # fence
        (140, 130, 120),  # wall
        (48, 88, 42),  # hedge
        (120, 120, 120),  # clutter (objects get their own colours)
    ],
    np.float32,
)


@dataclass(frozen=True)
class StyleTable:
    """Building styles: facade/roof/window colours and window layout per style index."""

    facade: NDArray[np.uint8]  # [S x 3] RGB
    roof: NDArray[np.uint8]  # [S x 3]
    window: NDArray[np.uint8]  # [S x 3]
    layout: NDArray[
        np.float32
    ]  # [S x 4] (floor_height_m, window_spacing_m, win_w_frac, win_h_frac)

    @property
    def size(self) -> int:
        return int(self.facade.shape[0])


FACADE_PALETTE: NDArray[np.float32] = np.array(
    [
        (214, 200, 170),  # sandstone
        (190, 110, 80),  # brick red
        (230, 226, 214),  # white render
        (200, 170, 110),  # ochre (Helsinki yellow)
        (150, 150, 150),  # concrete
        (170, 120, 100),  # terracotta
        (120, 130, 140),  # blue-grey
        (222, 196, 150),  # cream
    ],
    np.float32,
)


def make_styles(rng: np.random.Generator, n: int = 64) -> StyleTable:
    """``n`` seeded building styles drawn around the facade palette."""
    idx = rng.integers(0, len(FACADE_PALETTE), n)
    facade = FACADE_PALETTE[idx] * rng.uniform(0.8, 1.1, (n, 1)) + rng.normal(0, 8, (n, 3))
    roof = np.array([(90, 60, 50), (70, 70, 74), (110, 80, 60)], np.float32)[rng.integers(0, 3, n)]
    window = np.array([40, 50, 62], np.float32) + rng.normal(0, 6, (n, 3))
    layout = np.stack(
        [
            rng.uniform(2.9, 3.6, n),  # floor height
            rng.uniform(2.2, 3.8, n),  # window spacing along the facade
            rng.uniform(0.35, 0.6, n),  # window width / spacing
            rng.uniform(0.4, 0.6, n),  # window height / floor height
        ],
        axis=1,
    )
    return StyleTable(
        np.clip(facade, 0, 255).astype(np.uint8),
        np.clip(roof, 0, 255).astype(np.uint8),
        np.clip(window, 0, 255).astype(np.uint8),
        layout.astype(np.float32),
    )


@dataclass
class World:
    """Rasters of a 2.5D world (see the module docstring); all ``[H x W]`` arrays."""

    grid: RasterGrid
    height: NDArray[np.float32]
    base: NDArray[np.float32]
    albedo: NDArray[np.uint8]  # [H x W x 3]
    material: NDArray[np.uint8]
    style: NDArray[np.uint8]
    styles: StyleTable
    stats: Counter[str] = field(default_factory=Counter)
    lamps: list[tuple[float, float, float]] = field(default_factory=list)  # (x, y, z) m

    @property
    def max_height(self) -> float:
        return float(self.height.max()) if self.height.size else 0.0

    # ------------------------------------------------------------ coordinates

    def cv_points(self, xy: ArrayLike) -> NDArray[np.int32]:
        """World ``[N x 2]`` -> OpenCV fixed-point pixel coordinates (``SHIFT`` bits)."""
        uv = self.grid.world_to_pixel(np.asarray(xy, np.float64).reshape(-1, 2))
        return np.round(uv * _SCALE).astype(np.int32)

    def cell(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Nearest cell ``(v, u)`` index arrays of world points, clipped to the raster."""
        uv = np.round(self.grid.world_to_pixel(np.asarray(xy, np.float64).reshape(-1, 2)))
        u = np.clip(uv[:, 0].astype(np.int64), 0, self.grid.width - 1)
        v = np.clip(uv[:, 1].astype(np.int64), 0, self.grid.height - 1)
        return v, u

    def material_at(self, xy: ArrayLike) -> NDArray[np.uint8]:
        v, u = self.cell(xy)
        return self.material[v, u]

    def height_at(self, xy: ArrayLike) -> NDArray[np.float32]:
        v, u = self.cell(xy)
        return self.height[v, u]

    # ------------------------------------------------------------ drawing

    def _mask_polygon(self, rings: list[NDArray[np.float64]]) -> tuple[slice, slice, NDArray]:
        """Boolean mask of a polygon (rings: exterior then holes) over its bounding box."""
        pts = [self.cv_points(r) for r in rings]
        allp = np.concatenate(pts) / _SCALE
        u0 = max(int(np.floor(allp[:, 0].min())) - 1, 0)
        v0 = max(int(np.floor(allp[:, 1].min())) - 1, 0)
        u1 = min(int(np.ceil(allp[:, 0].max())) + 2, self.grid.width)
        v1 = min(int(np.ceil(allp[:, 1].max())) + 2, self.grid.height)
        if u1 <= u0 or v1 <= v0:
            return slice(0, 0), slice(0, 0), np.zeros((0, 0), bool)
        m = np.zeros((v1 - v0, u1 - u0), np.uint8)
        off = np.array([u0, v0], np.int32) * int(_SCALE)
        cv2.fillPoly(m, [p - off for p in pts], 1, lineType=cv2.LINE_8, shift=SHIFT)
        return slice(v0, v1), slice(u0, u1), m.astype(bool)

    def fill_polygon(
        self,
        rings: list[NDArray[np.float64]],
        material: int,
        height: float = 0.0,
        colour: tuple[int, int, int] | None = None,
        style: int = 0,
        keep_taller: bool = False,
    ) -> int:
        """Fill a polygon (world ``[N x 2]`` rings, holes after the exterior); returns the
        number of cells set. ``keep_taller`` leaves cells that are already taller."""
        sv, su, m = self._mask_polygon(rings)
        if not m.any():
            return 0
        if keep_taller:
            m &= self.height[sv, su] < height
        self.material[sv, su][m] = material
        self.height[sv, su][m] = height
        self.base[sv, su][m] = 0.0
        self.style[sv, su][m] = style
        if colour is not None:
            self.albedo[sv, su][m] = colour
        return int(m.sum())

    def draw_line(
        self,
        xy: ArrayLike,
        width_m: float,
        material: int,
        height: float = 0.0,
        colour: tuple[int, int, int] | None = None,
        exclude: NDArray[np.bool_] | None = None,
        over_lower: bool = False,
    ) -> None:
        """A polyline of ``width_m`` (at least one cell). Cells where ``exclude`` is set
        are left alone; ``over_lower`` sets only cells lower than ``height``."""
        pts = self.cv_points(xy)
        if len(pts) < 2:
            return
        allp = pts / _SCALE
        pad = int(np.ceil(width_m / self.grid.resolution)) + 2
        u0 = max(int(np.floor(allp[:, 0].min())) - pad, 0)
        v0 = max(int(np.floor(allp[:, 1].min())) - pad, 0)
        u1 = min(int(np.ceil(allp[:, 0].max())) + pad, self.grid.width)
        v1 = min(int(np.ceil(allp[:, 1].max())) + pad, self.grid.height)
        if u1 <= u0 or v1 <= v0:
            return
        m = np.zeros((v1 - v0, u1 - u0), np.uint8)
        off = np.array([u0, v0], np.int32) * int(_SCALE)
        thick = max(1, round(width_m / self.grid.resolution))
        cv2.polylines(m, [pts - off], False, 1, thick, cv2.LINE_8, SHIFT)
        mask = m.astype(bool)
        sv, su = slice(v0, v1), slice(u0, u1)
        if exclude is not None:
            mask &= ~exclude[sv, su]
        if over_lower:
            mask &= self.height[sv, su] < height
        self.material[sv, su][mask] = material
        self.height[sv, su][mask] = height
        self.base[sv, su][mask] = 0.0
        if colour is not None:
            self.albedo[sv, su][mask] = colour

    def add_box(
        self,
        center: tuple[float, float],
        size: tuple[float, float],
        yaw_deg: float,
        height: float,
        material: int,
        colour: tuple[int, int, int],
    ) -> int:
        """A box of footprint ``size`` = (along, across) metres rotated to compass
        ``yaw_deg`` (its long side along that heading); returns the cells set."""
        r = np.radians(yaw_deg)
        f = np.array([np.sin(r), np.cos(r)])  # along (east, north)
        lft = np.array([-f[1], f[0]])
        a, b = 0.5 * size[0], 0.5 * size[1]
        c = np.asarray(center, np.float64)
        ring = np.stack([c + a * f + b * lft, c + a * f - b * lft, c - a * f - b * lft])
        ring = np.vstack([ring, c - a * f + b * lft])
        return self.fill_polygon([ring], material, height, colour, keep_taller=True)

    def add_post(self, xy: tuple[float, float], height: float, radius_m: float = 0.12) -> None:
        """A thin vertical post (lamp, pole, signal, bollard): a disc of cells."""
        self.add_disc(xy, max(radius_m, 0.5 * self.grid.resolution), height, M_POST, (66, 68, 72))

    def add_disc(
        self,
        xy: tuple[float, float],
        radius_m: float,
        height: float,
        material: int,
        colour: tuple[int, int, int],
    ) -> None:
        """A solid vertical cylinder (radius at least half a cell: one cell)."""
        v, u = self._disc_cells(xy, radius_m)
        keep = self.height[v, u] < height
        v, u = v[keep], u[keep]
        self.height[v, u] = height
        self.base[v, u] = 0.0
        self.material[v, u] = material
        self.albedo[v, u] = colour

    def add_tree(
        self,
        xy: tuple[float, float],
        crown_radius_m: float,
        crown_base_m: float,
        top_m: float,
        colour: tuple[int, int, int],
        trunk_radius_m: float = 0.2,
    ) -> None:
        """A tree: a spheroid crown between ``crown_base_m`` and ``top_m`` floating on a
        trunk (a solid column whose bark turns into leaves at the crown's bottom)."""
        zc = 0.5 * (crown_base_m + top_m)
        half = 0.5 * (top_m - crown_base_m)
        v, u = self._disc_cells(xy, crown_radius_m)
        cx, cy = xy
        w = self.grid.pixel_to_world(np.stack([u, v], -1).astype(np.float64))
        rr = np.hypot(w[:, 0] - cx, w[:, 1] - cy) / crown_radius_m
        s = np.sqrt(np.clip(1.0 - rr**2, 0.0, 1.0))
        top = (zc + half * s).astype(np.float32)
        bot = (zc - half * s).astype(np.float32)
        free = self.height[v, u] < 0.3  # crowns overhang the ground, not buildings
        v, u, top, bot = v[free], u[free], top[free], bot[free]
        self.height[v, u] = top
        self.base[v, u] = bot
        self.material[v, u] = M_CROWN
        self.albedo[v, u] = colour
        tv, tu = self._disc_cells(xy, trunk_radius_m)
        self.height[tv, tu] = np.float32(zc + half)
        self.base[tv, tu] = np.float32(crown_base_m)
        self.material[tv, tu] = M_TRUNK
        self.albedo[tv, tu] = colour

    def _disc_cells(
        self, xy: tuple[float, float], radius_m: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        g = self.grid
        uc, vc = g.world_to_pixel(np.asarray(xy, np.float64))
        rc = radius_m / g.resolution
        n = int(np.ceil(rc)) + 1
        du, dv = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1))
        u = np.round(uc).astype(np.int64) + du.ravel()
        v = np.round(vc).astype(np.int64) + dv.ravel()
        d = np.hypot(u - uc, v - vc)
        keep = (d <= max(rc, 0.5)) | ((du.ravel() == 0) & (dv.ravel() == 0))
        keep &= (u >= 0) & (u < g.width) & (v >= 0) & (v < g.height)
        return v[keep], u[keep]


SHIFT = 4  # OpenCV sub-pixel bits for polygon and line drawing
_SCALE = float(1 << SHIFT)


def empty_world(
    xy_min: tuple[float, float],
    xy_max: tuple[float, float],
    resolution: float = WORLD_RESOLUTION_M,
    styles: StyleTable | None = None,
    ground: int = M_BARE,
) -> World:
    """A flat world of one ground material covering the box ``xy_min..xy_max`` (metres)."""
    grid = grid_for_bounds(xy_min, xy_max, resolution)
    h, w = grid.height, grid.width
    albedo = np.empty((h, w, 3), np.uint8)
    albedo[:] = BASE_COLOURS[ground].astype(np.uint8)
    return World(
        grid=grid,
        height=np.zeros((h, w), np.float32),
        base=np.zeros((h, w), np.float32),
        albedo=albedo,
        material=np.full((h, w), ground, np.uint8),
        style=np.zeros((h, w), np.uint8),
        styles=styles if styles is not None else make_styles(np.random.default_rng(0)),
    )
