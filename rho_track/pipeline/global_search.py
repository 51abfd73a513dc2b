"""Global localization: find the camera anywhere on the map, from the images and the
motion alone (no GPS, no prior position).

A histogram filter (Markov localization) over the whole map at a coarse resolution
(``pool`` x 0.5 m cells, 2 m by default) and ``num_rotations`` yaws keeps every
hypothesis alive exactly, with no particle to lose: the belief over 1.7 km^2 of Helsinki
at 2 m and 32 yaws is 15 M cells; a frame (encoding, coarse match, predict, update) takes
about 2 s on one thread of the 2-core machine (``bench/bench_global.py``).

- **Where a camera can be**: the prior is uniform over *walkable* cells (within
  ``walkable_margin_m`` of a road, path, cycleway or busway, or on a parking or playground
  area) and zero inside buildings; other open cells keep a small weight
  (``off_walkable``). It multiplies the belief after every prediction.
- **Map features once per map and checkpoint**: the model's map encoder over the whole map
  in overlapping tiles of the training tile's size (its GroupNorm statistics then match
  the ones it was trained with), each tile's centre kept, then average-pooled to the
  coarse cells, over the canvas padded by the template's reach (outside the map the
  encoder sees empty cells, as a tile that reaches past the map does). They are cached on
  disk (``cache_dir``; for Helsinki 15 MB, 32 s to compute on one thread), keyed by the
  padded raster, its grid, the weights' SHA-256 and the pooling.
- **Coarse matching**: the frame's BEV (the SUM-merged one of a panorama, the front view
  of a pinhole frame), average-pooled the same way, is correlated with the coarse map
  features over the whole map by the model's own FFT matching (``correlate``): the model's
  score of every coarse cell and yaw, calibrated (``/ T``) and tempered by
  ``temperature`` (consecutive frames err together).
- **Motion**: the odometry increment (``filters.GridFilter.predict``: the increment
  rotated by each yaw bin, blurred by its noise); without odometry each yaw bin moves
  forward by ``speed_mps`` (+-50 %, a walk's 1.5 m/s by default; a drive wants about 10)
  over the frame interval, so the images select the heading as well as the place; with
  visual odometry that has no scale (no GPS), the same step along VO's direction of
  travel, turned by VO's heading change (3 deg).
- **Lost**: after the lock the filter tracks on its own tiles; when its evidence (its
  update's log marginal likelihood times the frame's likelihood temperature, so frames
  tempered differently compare, ``LockWatch``) over the last ``lost_frames`` frames falls
  ``lost_drop_nats`` (at the frame's temperature) below its level (median over the
  ``level_frames`` frames before those, fewer soon after the lock, so a filter that goes
  astray then is found too), as when the camera was carried elsewhere, or when its tile
  has been off the map for ``lost_frames`` frames in a row (no volume to weigh it by: a
  filter that went on where its camera turned), the search starts again, with
  ``relock_share`` of its belief within ``relock_radius_m`` of the lost filter's estimate
  (``GlobalSearch.favour``). With ``lost_veto_m`` (off by default) a drop is forgiven
  (the watch forgets its recent frames) when the frame's own volume on the filter's tile
  peaks within that distance of the filter's prediction: the camera is where the filter
  expects it and the particles lag (a sharp turn the odometry missed: visual odometry
  loses its pair there), which the filter's volume samples correct.
- **Area**: ``area`` (an ENU box; ``--search-area``) or an initial position (the square
  within ``hint_radius_m`` of ``initial_xy``) confines the search: only that part of the
  map (with the template's reach and half a training tile around it) is encoded, and no
  camera is placed outside the box (``MapFeatures.window``), so time and memory follow
  the area (``bench_global --areas``).
- **Lock**: the position marginal's peak and the belief's mass within ``lock_radius_m`` of
  it; the search reports ``localized`` once that mass is at least ``lock_mass`` in
  ``lock_frames`` frames in a row and the model's fine matching agrees (``FineCheck``:
  the per-frame pose on the tile around the mode within ``verify_m`` of it in
  ``verify_share`` of those frames), and the estimate of that mode. While ``searching`` the
  estimate is the whole belief's mean and covariance: its spread, never a confident point.
- **Hand-off**: at the lock the tile tracker starts from the mode (a GPS-like prior mixed
  with the tile's volume); its first estimate must lie within ``lock_radius_m`` and
  ``handoff_yaw_deg`` of the mode (``handoff_check``), else it is dropped, the frame stays
  ``searching`` and the next frame tries again: a right mode whose volume's best heading
  there points across the street must not start a filter that drives sideways.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor

from filters import Estimate, GridFilter, GridFilterConfig, OdometryNoise
from filters.grid import belief_estimate
from filters.likelihood import cell_poses
from rho_track._logger import logger
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.io_utils import atomic_write_bytes
from rho_track.model.checkpoint import weights_sha256
from rho_track.model.matching import correlate, fft_size, make_templates, map_spectra
from rho_track.model.rho import RhoModel
from rho_track.osm.classes import AREAS, WAYS
from rho_track.osm.map import OsmMap, map_tile
from rho_track.osm.raster import RasterGrid
from rho_track.pipeline.volumes import EncodedFrame, VolumeMatcher, readout_pose

F64 = NDArray[np.float64]
WALKABLE_WAYS = ("road", "path", "cycleway", "busway")
WALKABLE_AREAS = ("parking", "playground")


@dataclass(frozen=True)
class SearchConfig:
    pool: int = 4  # coarse cells of pool x 0.5 m
    num_rotations: int = 32  # yaw bins of the belief
    temperature: float = 8.0  # extra tempering of the coarse likelihood (consecutive frames)
    lock_mass: float = 0.95  # the dominant mode's share of the belief ...
    lock_radius_m: float = 8.0  # ... within this radius of the peak ...
    lock_frames: int = 5  # ... in this many frames in a row: localized
    walkable_margin_m: float = 6.0  # walkable: within this of a road, path, ...
    off_walkable: float = 1e-3  # prior weight of open cells that are not walkable
    speed_mps: float = 1.5  # without odometry: forward at this speed (+-50 %; a walk)
    # after the lock, the filter is lost (back to the search) when its evidence over the
    # last lost_frames frames falls lost_drop_nats below its level over the level_frames
    # before them
    lost_drop_nats: float = 6.0  # 0: never
    lost_frames: int = 3
    level_frames: int = 10
    # ... unless the frame's own volume on the filter's tile peaks within lost_veto_m of
    # the filter's prediction (the drop is forgiven; 0: no veto). Off: measured at 5 m
    # (bench/README.md, Global localization), frames localized 1,090 -> 1,103 with the
    # log's odometry (false-lock frames 3 -> 3), 826 -> 937 with VO (31 -> 54), 232 -> 360
    # without odometry (56 -> 98): more of the track, but more confident wrong places
    # (the tile is centred on the prediction, so a drifting filter's volume peaks near it)
    lost_veto_m: float = 0.0
    # where to search (ENU x0, y0, x1, y1; None: the whole map), and with an initial
    # position (``initial_xy``, a hint) the square within hint_radius_m of it
    area: tuple[float, float, float, float] | None = None
    hint_radius_m: float = 60.0
    always: bool = False  # search first even when the log has GPS (its fixes wait for the lock)
    # the lock also needs the fine volume on the model's tile around the mode to peak
    # within verify_m of it in verify_share of the lock_frames frames (0: no fine check)
    verify_m: float = 5.0
    verify_share: float = 0.6
    # at the lock the filter starts from the mode as a GPS-like prior mixed with the tile's
    # volume; True: from poses drawn from the mode's cells and yaw bins (mode_poses), which
    # keep the search's heading but not the fine volume's position (bench_global drive300
    # without odometry: 125 false-lock frames against 0)
    start_from_mode_poses: bool = False
    # otherwise: the particles' headings weighed by the mode's (``mode_heading``), this share
    # of it uniform (1: the volume's headings alone), and with start_speed_hint half their
    # speeds about speed_mps. Both off: measured together (bench/README.md, Global
    # localization), 106 -> 96 false-lock frames with VO but 77 -> 127 without odometry
    heading_uniform_share: float = 1.0
    start_speed_hint: bool = False
    # the hand-off: the filter's first estimate must be within lock_radius_m and
    # handoff_yaw_deg of the mode it started from, else the search goes on (and tries
    # again at the next frame). bench_global drive302 with VO started 19.7 m and 92 deg
    # off a mode 2 m and 0 deg off the camera and drove sideways to 127 m. Measured
    # (bench/README.md, Global localization): with VO false-lock frames 122 -> 67; with
    # the log's odometry all ten sequences the same; without odometry one right lock
    # refused (drive300 localized 11 frames later), the other nine the same
    handoff_check: bool = True
    handoff_yaw_deg: float = 45.0
    # after the lock a frame is reported localized only while the filter's position spread
    # (the root of its covariance's trace) is at most settled_sd_m; a wider one (a filter
    # still over two places just after its lock: bench_global drive302 with the log's
    # odometry, sd 5-7 m and its mean 10-12 m off for three frames) is reported searching,
    # its estimate and covariance published as they are. 0: off. At 4 m (bench/README.md,
    # Global localization) false-lock frames with the log's odometry 6 -> 3, with VO
    # 67 -> 31, without odometry 77 -> 56, for 8, 56 and 37 frames fewer localized
    # (without odometry PR@5m over the localized frames 64.3 -> 71.1)
    settled_sd_m: float = 4.0
    # after a lost lock the search starts again with relock_share of its belief within
    # relock_radius_m of the lost filter's last estimate (0: uniform over the map again)
    relock_share: float = 0.5
    relock_radius_m: float = 100.0
    # the particle filter the lock starts injects at most this share of volume samples
    # per frame (None: its own ``inject_max``). Without GPS its recovery samples come from
    # its own tile, whose look-alike places along a street it jumped to at weak frames
    # (bench_global drive300 with VO). Off: measured at 0.01 (bench/README.md, Global
    # localization), VO false-lock frames 122 -> 109 but the log's odometry 4 -> 11
    inject_max_after_lock: float | None = None

    def area_for(
        self, hint: tuple[float, float] | None
    ) -> tuple[float, float, float, float] | None:
        """The area to search: ``area``, else the square within ``hint_radius_m`` of an
        initial position ``hint``, else None (the whole map)."""
        if self.area is not None or hint is None:
            return self.area
        r = self.hint_radius_m
        return (hint[0] - r, hint[1] - r, hint[0] + r, hint[1] + r)

    def __post_init__(self) -> None:
        check(
            self,
            at_least={
                "pool": 1,
                "num_rotations": 4,
                "lock_frames": 1,
                "lost_frames": 1,
                "level_frames": 1,
            },
            positive=(
                "temperature",
                "lock_radius_m",
                "speed_mps",
                "hint_radius_m",
                "relock_radius_m",
                "handoff_yaw_deg",
            ),
            non_negative=(
                "walkable_margin_m",
                "lost_drop_nats",
                "lost_veto_m",
                "verify_m",
                "settled_sd_m",
            ),
            fraction=(
                "lock_mass",
                "off_walkable",
                "verify_share",
                "relock_share",
                "heading_uniform_share",
                "inject_max_after_lock",
            ),
        )
        a = self.area
        if a is not None and not (a[0] < a[2] and a[1] < a[3]):
            raise ConfigError(f"SearchConfig.area {a}: needs x0 < x1 and y0 < y1 (ENU metres)")


@dataclass
class MapFeatures:
    """The whole map's coarse neural features and where a camera can be."""

    features: Tensor  # [1, M, Hc, Wc]
    grid: RasterGrid  # of the coarse cells
    log_prior: F64  # [Hc, Wc]: log of the prior weight of each cell (-inf: a building)

    def window(self, area: tuple[float, float, float, float], reach_m: float) -> MapFeatures:
        """The features of the cells within ``reach_m`` of ``area`` (ENU x0, y0, x1, y1),
        with no camera outside ``area`` itself: the search of a smaller area, which costs
        in proportion to it. ValueError when no walkable cell of the map is in it."""
        x0, y0, x1, y1 = area
        (u0, v0, u1, v1), sub = pixel_box(self.grid, area, reach_m)
        xs, ys = cell_centres(sub)
        inside = ((ys >= y0) & (ys <= y1))[:, None] & ((xs >= x0) & (xs <= x1))[None, :]
        prior = np.where(inside, self.log_prior[v0:v1, u0:u1], -np.inf)
        if not np.isfinite(prior).any():
            raise ValueError(f"search area {area} has no place a camera can be on the map")
        return MapFeatures(self.features[..., v0:v1, u0:u1].contiguous(), sub, prior)


def cell_centres(grid: RasterGrid) -> tuple[F64, F64]:
    """The x of each column's cells and the y of each row's cells of ``grid`` (ENU m)."""
    return (grid.x0 + np.arange(grid.width) * grid.resolution,
            grid.y0 - np.arange(grid.height) * grid.resolution)  # fmt: skip


def pixel_box(
    grid: RasterGrid, area: tuple[float, float, float, float], margin_m: float
) -> tuple[tuple[int, int, int, int], RasterGrid]:
    """The pixels ``(u0, v0, u1, v1)`` (end exclusive) of ``grid`` within ``margin_m`` of
    the ENU box ``area`` (x0, y0, x1, y1), clipped to the grid, and their grid.
    ValueError: none."""
    x0, y0, x1, y1 = area
    (ua, va), (ub, vb) = grid.world_to_pixel([(x0 - margin_m, y1 + margin_m),
                                              (x1 + margin_m, y0 - margin_m)])  # fmt: skip
    u0, v0 = max(int(np.floor(ua)), 0), max(int(np.floor(va)), 0)
    u1, v1 = min(int(np.ceil(ub)) + 1, grid.width), min(int(np.ceil(vb)) + 1, grid.height)
    if u1 <= u0 or v1 <= v0:
        raise ValueError(f"search area {area} is outside the map")
    x, y = (float(v) for v in grid.pixel_to_world((u0, v0)))
    return (u0, v0, u1, v1), RasterGrid(x, y, grid.resolution, u1 - u0, v1 - v0)


def walkable_prior(
    canvas: NDArray[np.uint8], res: float, pool: int, margin_m: float, off: float
) -> F64:
    """Log prior ``[Hc, Wc]`` of the coarse cells of a raster ``canvas`` (module
    docstring)."""
    ways = np.isin(canvas[1], [WAYS.index(n) + 1 for n in WALKABLE_WAYS])
    areas = np.isin(canvas[0], [AREAS.index(n) + 1 for n in WALKABLE_AREAS])
    building = canvas[0] == AREAS.index("building") + 1
    r = max(1, round(margin_m / res))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    near = cv2.dilate(ways.astype(np.uint8), kernel) > 0
    walk = (near | areas) & ~building
    h, w = (canvas.shape[1] // pool) * pool, (canvas.shape[2] // pool) * pool
    blocks = (h // pool, pool, w // pool, pool)
    walk_c = walk[:h, :w].reshape(blocks).any(axis=(1, 3))
    built_c = building[:h, :w].reshape(blocks).mean(axis=(1, 3)) > 0.75
    prior = np.where(walk_c, 1.0, off)
    prior[built_c & ~walk_c] = 0.0
    with np.errstate(divide="ignore"):
        return np.log(prior)


def coarse_grid(grid: RasterGrid, pool: int, height: int, width: int) -> RasterGrid:
    """The grid of ``pool`` x ``pool`` blocks of ``grid``'s pixels (block centres)."""
    off = (pool - 1) / 2 * grid.resolution
    return RasterGrid(grid.x0 + off, grid.y0 - off, grid.resolution * pool, width, height)


def encode_map(model: RhoModel, raster: NDArray[np.uint8], pool: int, batch: int = 16) -> Tensor:
    """The map encoder over a whole raster in tiles of the training tile's size (stride
    half of it, each tile's centre half kept), average-pooled by ``pool``: ``[1, M, Hc,
    Wc]``."""
    canvas = torch.from_numpy(raster.astype(np.int64))
    _, h, w = canvas.shape
    t = model.cfg.tile_size_px
    s = t // 2
    q = (t - s) // 2  # the kept centre: rows [q, q + s) of each tile
    hp, wp = -(-h // s) * s, -(-w // s) * s
    padded = F.pad(canvas, (q, wp - w + t - s - q, q, hp - h + t - s - q))
    starts = [(i, j) for i in range(0, hp, s) for j in range(0, wp, s)]
    out = torch.zeros(1, model.cfg.matching_dim, hp, wp)
    with torch.inference_mode():
        for b in range(0, len(starts), batch):
            chunk = starts[b : b + batch]
            tiles = torch.stack([padded[:, i : i + t, j : j + t] for i, j in chunk])
            f = model.map_encoder(tiles)
            for (i, j), fi in zip(chunk, f, strict=True):
                out[0, :, i : i + s, j : j + s] = fi[:, q : q + s, q : q + s]
        hc, wc = h // pool, w // pool
        return F.avg_pool2d(out[..., :h, :w], pool)[..., :hc, :wc].contiguous()


def default_cache_dir() -> Path:
    """``$RHO_TRACK_CACHE``, else ``$XDG_CACHE_HOME/rho-track``, else ``~/.cache/rho-track``
    (a ``map_features`` folder in it)."""
    env = os.environ.get("RHO_TRACK_CACHE")
    if env:
        return Path(env) / "map_features"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rho-track" / "map_features"


def map_features(
    model: RhoModel,
    osm: OsmMap,
    config: SearchConfig,
    cache_dir: str | os.PathLike[str] | None,
    area: tuple[float, float, float, float] | None = None,
) -> MapFeatures:
    """The coarse map features, from the cache when it has them (module docstring);
    ``area`` (ENU x0, y0, x1, y1): only the map within the template's reach and half a
    training tile of it is encoded, and the search is confined to it
    (``MapFeatures.window``). ValueError: an area with no place for a camera."""
    c = config
    canvas, g0 = osm.canvas, osm.grid
    reach_m = model.radius * g0.resolution
    if area is not None:  # the raster around the area only: cost in proportion to it
        m = reach_m + 0.5 * model.cfg.tile_size_px * g0.resolution
        (u0, v0, u1, v1), g0 = pixel_box(g0, area, m)
        canvas = canvas[:, v0:v1, u0:u1]
    # the canvas padded by the template's reach: outside the map the encoder sees empty
    # cells, as a tile that reaches past the map does, not nothing
    pad = -(-model.radius // c.pool) * c.pool
    canvas = np.pad(canvas, ((0, 0), (pad, pad), (pad, pad)))
    g = RasterGrid(g0.x0 - pad * g0.resolution, g0.y0 + pad * g0.resolution, g0.resolution,
                   g0.width + 2 * pad, g0.height + 2 * pad)  # fmt: skip
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(canvas).tobytes())
    h.update(repr((g.x0, g.y0, g.resolution, g.width, g.height, c.pool)).encode())
    h.update(weights_sha256(model.state_dict()).encode())
    path = Path(cache_dir) / f"{h.hexdigest()[:32]}.npy" if cache_dir is not None else None
    feats = None
    if path is not None and path.is_file():
        try:
            feats = torch.from_numpy(np.load(path, allow_pickle=False))
        except (OSError, ValueError):
            logger.warning("%s: unreadable map feature cache, computing it again", path)
    if feats is None:
        feats = encode_map(model, canvas, c.pool)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, _npy_bytes(feats.numpy().astype(np.float32)))
    prior = walkable_prior(canvas, g.resolution, c.pool, c.walkable_margin_m, c.off_walkable)
    hc, wc = feats.shape[-2:]
    out = MapFeatures(feats, coarse_grid(g, c.pool, hc, wc), prior[:hc, :wc])
    return out if area is None else out.window(area, reach_m)


def _npy_bytes(a: NDArray[np.float32]) -> bytes:
    b = io.BytesIO()
    np.save(b, a, allow_pickle=False)
    return b.getvalue()


def coarse_template(
    enc: EncodedFrame, model: RhoModel, pool: int
) -> tuple[Tensor, Tensor, tuple[int, int]]:
    """The frame's BEV for the coarse match, average-pooled by ``pool`` (the SUM-merged one
    of a panorama, view 0 of a pinhole frame) with its mask and its camera row/col: a
    pooled cell is valid when a quarter of its cells are."""
    t = enc.templates
    if t.merged is not None and t.merged_valid is not None:
        bev, valid = t.merged, t.merged_valid
        rc = (model.radius, model.radius)
    else:
        rows, cols = model.view_shape
        bev, valid = enc.f_bev[:, 0], enc.valid[:, 0]
        rc = (rows, cols // 2)
    w = valid.to(bev.dtype)[:, None]
    num = F.avg_pool2d(bev * w, pool, ceil_mode=True)
    den = F.avg_pool2d(w, pool, ceil_mode=True)
    return num / den.clamp_min(1e-6), den[:, 0] >= 0.25, (rc[0] // pool, rc[1] // pool)


@dataclass
class FineCheck:
    """Whether the model's fine matching agrees with a mode of the coarse search: the
    per-frame pose of the volume on the model's tile (``half_m``) around the mode lies
    within ``radius_m`` of it. On the benchmark's false locks the coarse belief held 95 %
    on a look-alike place for frames on end while this pose lay 15-20 m from it; at the
    right place it is mostly within 2 m (``bench/trace_global.py``)."""

    matcher: VolumeMatcher
    osm: OsmMap
    half_m: float
    radius_m: float

    def __call__(self, enc: EncodedFrame, est: Estimate) -> bool:
        x, y = float(est.pose[0]), float(est.pose[1])
        tile = map_tile(self.osm, x, y, self.half_m)
        if tile is None:
            return False
        vol, _ = self.matcher.scored_volume(enc, tile)
        p = readout_pose(vol, tile.grid)
        return float(np.hypot(p[0] - x, p[1] - y)) <= self.radius_m


class GlobalSearch:
    """The whole-map histogram filter of one sequence (module docstring): ``step`` per
    frame."""

    def __init__(
        self,
        feats: MapFeatures,
        model: RhoModel,
        temperature: float,
        config: SearchConfig = SearchConfig(),
        odometry: OdometryNoise | None = None,
        check: Callable[[EncodedFrame, Estimate], bool] | None = None,
    ) -> None:
        """``check``: the fine check of a mode before the lock (``FineCheck``; None: the
        coarse belief alone decides)."""
        self.feats, self.model, self.config, self.check = feats, model, config, check
        self.agree: list[bool] = []  # the fine check of each frame of the current run
        self.temperature = float(temperature)  # the checkpoint's calibration (of the camera)
        k = config.num_rotations
        self.filter = GridFilter(feats.grid, GridFilterConfig(num_yaw_bins=k), odometry)
        self.filter.update_log_likelihood(
            np.broadcast_to(feats.log_prior, (k, *feats.log_prior.shape))
        )
        self._spectra: dict[int, list[Tensor]] = {}
        self.frames = 0
        self.run = 0  # frames in a row with the mode above lock_mass
        self.localized = False

    def favour(self, xy: F64, radius_m: float, share: float) -> None:
        """Give the cells within ``radius_m`` of ``xy`` ``share`` of the belief, the rest
        of the map the rest (each part keeps its own shape): the search after a lost lock
        starts near the lost filter, since a lock is lost on a stretch of weak frames as
        often as by a camera carried elsewhere (no-op for a share of 0 or a disc that
        holds none or all of the belief)."""
        if share <= 0.0:
            return
        xs, ys = cell_centres(self.feats.grid)
        near = (xs[None, :] - xy[0]) ** 2 + (ys[:, None] - xy[1]) ** 2 <= radius_m**2
        m_in = float(np.exp(self.filter.log_belief).sum(axis=0)[near].sum())
        if not 0.0 < m_in < 1.0:
            return
        add = np.where(near, np.log(share / m_in), np.log((1.0 - share) / (1.0 - m_in)))
        self.filter.update_log_likelihood(np.broadcast_to(add, self.filter.log_belief.shape))

    def log_likelihood(self, enc: EncodedFrame, temperature: float | None = None) -> F64:
        """The coarse match's tempered log-likelihood ``[K, Hc, Wc]`` of every cell."""
        c = self.config
        bev, valid, rc = coarse_template(enc, self.model, c.pool)
        r = max(rc[0], rc[1], bev.shape[-1] - rc[1], bev.shape[-2] - rc[0])
        f = self.feats.features
        n = fft_size(f.shape[-2], f.shape[-1], r)
        with torch.inference_mode():
            if n not in self._spectra:  # the map's spectra: once per FFT size, not per frame
                self._spectra[n] = map_spectra(f, n)
            tm = make_templates(bev, valid, c.num_rotations, rc, r)
            s = correlate(f, tm, self._spectra[n], scale=self.model.log_temperature.exp())[0]
        t = (temperature or self.temperature) * c.temperature
        return np.asarray(s.numpy(), np.float64) / t

    def step(
        self,
        enc: EncodedFrame | None,
        delta: F64 | None,
        dt: float | None,
        temperature: float | None = None,
        unscaled: F64 | None = None,
    ) -> Estimate:
        """Predict (odometry, or the forward model), apply the prior, update with the
        frame's coarse match (``enc`` None: no image, prediction only); the estimate
        (module docstring). ``temperature``: the frame's calibration, if not the search's
        own; ``unscaled`` (``delta`` None): an increment of unknown length (VO without a
        scale), whose direction and turn alone are used, at the forward model's speed."""
        c, gf = self.config, self.filter
        if self.frames > 0:
            if delta is not None:
                gf.predict(delta)
            else:  # forward along each yaw bin at the typical speed, half of it either way
                step = c.speed_mps * (dt if dt is not None and dt > 0 else 1.0)
                inc, yaw_sd = np.array([step, 0.0, 0.0]), 15.0
                if unscaled is not None:  # VO's direction of travel and its turn
                    n = float(np.hypot(unscaled[0], unscaled[1]))
                    d = unscaled[:2] / n if n > 1e-9 else np.array([1.0, 0.0])
                    inc, yaw_sd = np.array([d[0] * step, d[1] * step, unscaled[2]]), 3.0
                gf.predict(inc, OdometryNoise(0.5, 0.25 * step, yaw_sd, 0.0, 0.05))
        terms = []  # the prior again (the motion blurred it), the image's evidence
        if self.frames > 0:
            terms.append(self.feats.log_prior[None])
        if enc is not None:
            terms.append(self.log_likelihood(enc, temperature))
        if terms:
            gf.update_log_likelihood(sum(terms[1:], terms[0]))
        self.frames += 1
        prob = np.exp(gf.log_belief)  # once per frame: 15 M cells for a whole city map
        est, mass = self.mode(prob)
        if mass >= c.lock_mass:
            self.run += 1
            if self.check is not None and enc is not None:
                self.agree = [*self.agree, self.check(enc, est)][-c.lock_frames :]
        else:
            self.run, self.agree = 0, []
        need = math.ceil(c.verify_share * c.lock_frames) if self.check is not None else 0
        self.localized = self.run >= c.lock_frames and sum(self.agree) >= need
        return est if self.localized else belief_estimate(prob, self.feats.grid)

    def _mode_window(self, prob: F64 | None) -> tuple[F64, RasterGrid, float]:
        """The belief ``[K, h, w]`` within ``lock_radius_m`` of the position marginal's
        peak (zero outside the disc; the peak cell alone if all of it underflowed), the
        window's grid, and its mass."""
        g = self.feats.grid
        if prob is None:
            prob = np.exp(self.filter.log_belief)
        pos = prob.sum(axis=0)
        h, w = pos.shape
        v, u = (int(i) for i in np.unravel_index(int(np.argmax(pos)), pos.shape))
        r = int(np.ceil(self.config.lock_radius_m / g.resolution))
        v0, v1, u0, u1 = max(v - r, 0), min(v + r + 1, h), max(u - r, 0), min(u + r + 1, w)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        inside = (vv - v) ** 2 + (uu - u) ** 2 <= r * r
        win = prob[:, v0:v1, u0:u1] * inside[None]
        mass = float(win.sum())
        x0, y0 = (float(a) for a in g.pixel_to_world((u0, v0)))
        region = RasterGrid(x0, y0, g.resolution, u1 - u0, v1 - v0)
        if mass <= 0.0:  # nothing there (underflow): the peak cell alone
            win = np.zeros_like(win)
            win[:, v - v0, u - u0] = 1.0
        return win, region, mass

    def mode(self, prob: F64 | None = None) -> tuple[Estimate, float]:
        """The belief's dominant mode (peak of the position marginal and the cells within
        ``lock_radius_m``: their mean pose and covariance) and its mass. ``prob``: the
        belief as probabilities, if already at hand."""
        win, region, mass = self._mode_window(prob)
        return belief_estimate(win, region), mass

    def mode_heading(self, uniform_share: float) -> F64:
        """``[K]`` the heading of the dominant mode: its belief summed over its cells per
        yaw bin (bin i centred on i * 360 / K deg), mixed with ``uniform_share`` of a
        uniform heading, so a frame's volume can still overrule it."""
        win, _, _ = self._mode_window(None)  # never all zero: the peak cell at worst
        p = win.sum(axis=(1, 2))
        return (1.0 - uniform_share) * p / p.sum() + uniform_share / len(p)

    def mode_poses(self, n: int, rng: np.random.Generator) -> F64:
        """``[n x 3]`` poses drawn from the dominant mode's cells and yaw bins by their
        belief, uniform within a cell and a bin: the filter starts from them at the lock,
        with the heading the search found (on a straight street the mode can hold both
        directions; a heading drawn from one frame's volume was the wrong one there)."""
        win, region, _ = self._mode_window(None)
        k = win.shape[0]
        p = win.ravel() / win.sum()
        poses = cell_poses(region, k).reshape(-1, 3)[rng.choice(p.size, n, p=p)]
        half = 0.5 * np.array([region.resolution, region.resolution, 360.0 / k])
        poses += rng.uniform(-half, half, (n, 3))
        poses[:, 2] %= 360.0
        return poses


@dataclass
class LockWatch:
    """Whether a filter that the search started is still where the images are (module
    docstring, Lost)."""

    config: SearchConfig
    level: list[float] = field(default_factory=list)  # its untempered log_ml before the recent
    recent: list[float] = field(default_factory=list)  # ... and over its last lost_frames
    off: int = 0  # frames in a row whose filter tile was off the map

    def lost(self, log_ml: float, scale: float = 1.0, temperature: float = 1.0) -> bool:
        """One frame's evidence of the filter; ``scale``: the frame's nats against a
        panorama's (``VolumeMatcher.evidence_scale``); ``temperature``: the likelihood
        temperature ``log_ml`` was tempered by. The evidence is kept untempered
        (``log_ml * temperature``) and the drop compared with ``lost_drop_nats`` at the
        current frame's temperature, so a run at one temperature is judged as in tempered
        nats, and a temperature that changes (a filter whose visual odometry gains its
        scale after the lock, 2 -> 3: a third of every score gone) is no drop
        (bench_global drive300 with visual odometry: three right locks lost six frames
        after each). The level is the ``level_frames``
        frames before the last ``lost_frames``, a window that moves on with the track, so
        a filter that drifts away after a stretch of strong frames is found against
        those, not against its first frames after the lock (bench_global walk204 with
        visual odometry: 10 nats a frame at the lock, 16 later, then 5 for 29 frames up
        to 23 m off), and one that goes astray within ``level_frames`` of its lock is
        found as well (from the lock's sixth frame on with the defaults: three of level,
        three recent)."""
        c = self.config
        self.off = 0
        if c.lost_drop_nats <= 0:
            return False
        self.recent.append(log_ml * temperature)
        if len(self.recent) > c.lost_frames:
            self.level = [*self.level, self.recent.pop(0)][-c.level_frames :]
        if len(self.recent) < c.lost_frames or len(self.level) < min(3, c.level_frames):
            return False
        drop = float(np.median(self.level)) - float(np.mean(self.recent))
        return drop > scale * c.lost_drop_nats * temperature

    def forgive(self) -> None:
        """Forget the recent frames (a drop explained otherwise): the next
        ``lost_frames`` frames are compared with the level afresh."""
        self.recent.clear()

    def off_map(self) -> bool:
        """One frame whose filter tile is off the map (no volume: the filter can only
        predict): lost at the ``lost_frames``-th such frame in a row. The search keeps
        every camera on the map, so a filter that left it has left its camera (bench_global
        walk204 without odometry: the filter went on straight off the map's edge where the
        camera turned back, and was reported localized for 64 frames of prediction)."""
        if self.config.lost_drop_nats <= 0:
            return False
        self.off += 1
        return self.off >= self.config.lost_frames
