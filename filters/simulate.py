"""Simulated likelihood volumes with a known truth, trajectories and drifting odometry:
the inputs of the filters' tests and benchmarks (bench/bench_filters.py), no model needed.

A volume is a mixture of separable Gaussian blobs over (x, y, yaw) on a tile plus a
uniform background, log-normalized over the tile (the model -> filters contract).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from filters.likelihood import logsumexp
from rho_track.geo import between, compose, yaw_difference
from rho_track.osm.raster import RasterGrid

F64 = NDArray[np.float64]
RES = 0.5


def tile_grid(
    center_xy: tuple[float, float] | F64, half_size_m: float, res: float = RES
) -> RasterGrid:
    """A square tile on the world lattice around ``center_xy`` (as OsmMap.tile builds it)."""
    n = round(2.0 * half_size_m / res)
    uc, vc = round(float(center_xy[0]) / res), round(-float(center_xy[1]) / res)
    return RasterGrid((uc - n // 2) * res, -(vc - n // 2) * res, res, n, n)


@dataclass(frozen=True)
class Blob:
    pose: tuple[float, float, float]  # (x_m, y_m, yaw_deg)
    sigma_m: float = 1.0
    sigma_deg: float = 5.0
    weight: float = 1.0


def _blobs(grid: RasterGrid, num_yaw: int, blobs: list[Blob], per_tile: bool) -> F64:
    """``sum_i w_i g_i`` on the tile's cells ``[K, H, W]``: Gaussians of peak 1, or
    (``per_tile``) each normalized to sum 1 on the tile and its weight a share of all."""
    xs = grid.x0 + np.arange(grid.width) * grid.resolution
    ys = grid.y0 - np.arange(grid.height) * grid.resolution
    yaws = np.arange(num_yaw) * 360.0 / num_yaw
    total_w = sum(b.weight for b in blobs)
    p = np.zeros((num_yaw, grid.height, grid.width))
    for b in blobs:
        gx = np.exp(-0.5 * ((xs - b.pose[0]) / b.sigma_m) ** 2)
        gy = np.exp(-0.5 * ((ys - b.pose[1]) / b.sigma_m) ** 2)
        gk = np.exp(-0.5 * (yaw_difference(yaws, b.pose[2]) / b.sigma_deg) ** 2)
        blob = gk[:, None, None] * gy[None, :, None] * gx[None, None, :]
        if not per_tile:
            p += b.weight * blob
        elif (s := blob.sum()) > 0:
            p += (b.weight / total_w) * blob / s
    return p


def blob_volume(
    grid: RasterGrid, num_yaw: int, blobs: list[Blob], background: float = 0.02
) -> NDArray[np.float32]:
    """log of ``(1 - background) * sum_i w_i blob_i + background * uniform``, ``[K, H, W]``."""
    p = _blobs(grid, num_yaw, blobs, per_tile=True)
    p = (1.0 - background) * p + background / p.size
    return np.log(p / p.sum()).astype(np.float32)


def score_volume(
    grid: RasterGrid, num_yaw: int, blobs: list[Blob], background: float = 1e-3
) -> tuple[NDArray[np.float32], float]:
    """One frame's score field on any tile: ``log(sum_i w_i g_i + background)`` with
    unnormalized Gaussians ``g_i`` (peak 1), as ``(volume, log_evidence)``: the volume is
    normalized over the tile's cells and ``log_evidence`` is its log-normalizer, so the
    scores of two tiles of one frame agree where they overlap (the contract of
    ``VolumeLikelihood.log_score``; ``blob_volume`` normalizes each blob on its tile)."""
    score = np.log(_blobs(grid, num_yaw, blobs, per_tile=False) + background)
    lse = logsumexp(score)
    return (score - lse).astype(np.float32), lse


def frame_volume(
    grid: RasterGrid,
    num_yaw: int,
    truth: F64,
    rng: np.random.Generator,
    meas_sd_m: float = 0.3,
    sigma_m: float = 1.0,
    sigma_deg: float = 5.0,
    num_distractors: int = 2,
    distractor_weight: float = 0.6,
) -> NDArray[np.float32]:
    """A frame's volume: a blob near the truth (centre jittered by ``meas_sd_m``) and
    distractor blobs at random places and headings on the tile."""
    c = truth[:2] + rng.normal(0, meas_sd_m, 2)
    blobs = [Blob((float(c[0]), float(c[1]), float(truth[2])), sigma_m, sigma_deg, 1.0)]
    x0, y0, x1, y1 = grid.extent
    for _ in range(num_distractors):
        blobs.append(
            Blob(
                (rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0, 360)),
                sigma_m,
                sigma_deg,
                distractor_weight,
            )
        )
    return blob_volume(grid, num_yaw, blobs)


def trajectory(
    n: int,
    rng: np.random.Generator,
    step_m: float = 1.5,
    turn_sd_deg: float = 4.0,
    start: tuple[float, float, float] = (0.0, 0.0, 30.0),
) -> F64:
    """A smooth ground-truth path ``[n x 3]``: constant speed, random-walk turn rate."""
    poses = [np.array(start, np.float64)]
    rate = 0.0
    for _ in range(n - 1):
        rate = 0.8 * rate + rng.normal(0, turn_sd_deg)
        poses.append(compose(poses[-1], [step_m, 0.0, rate]))
    return np.stack(poses)


def drifting_odometry(
    truth: F64,
    rng: np.random.Generator,
    scale_bias: float = 0.03,
    yaw_bias_deg: float = 0.3,
    sd_m: float = 0.03,
    sd_deg: float = 0.3,
) -> F64:
    """Measured increments ``[n-1 x 3]``: the true ones with a scale bias, a heading bias
    per increment (the odometry drifts) and white noise."""
    d = between(truth[:-1], truth[1:])
    out = d.copy()
    out[:, :2] = d[:, :2] * (1.0 + scale_bias) + rng.normal(0, sd_m, (len(d), 2))
    out[:, 2] = d[:, 2] + yaw_bias_deg + rng.normal(0, sd_deg, len(d))
    return out


def dead_reckoning(start: F64, deltas: F64) -> F64:
    poses = [np.asarray(start, np.float64)]
    for d in deltas:
        poses.append(compose(poses[-1], d))
    return np.stack(poses)


def position_errors(est: F64, truth: F64) -> F64:
    return np.asarray(np.hypot(est[..., 0] - truth[..., 0], est[..., 1] - truth[..., 1]))


def yaw_errors(est: F64, truth: F64) -> F64:
    return np.abs(yaw_difference(est[..., 2], truth[..., 2]))


def kidnap(truth: F64, i: int, shift_xy: tuple[float, float], dyaw_deg: float) -> F64:
    """The same path from frame ``i`` on, moved rigidly: frame ``i`` shifted by
    ``shift_xy`` and turned by ``dyaw_deg``, the later frames following it."""
    out = truth.copy()
    start = truth[i] + np.array([shift_xy[0], shift_xy[1], dyaw_deg])
    out[i:] = compose(np.broadcast_to(start, truth[i:].shape), between(truth[i], truth[i:]))
    return out
