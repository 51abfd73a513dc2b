"""Posterior summaries of a particle set: the pose estimate with its covariance, the
dominant mode, the prediction the next tile is centred on, the tile that covers it, and
the normalized innovation of a GPS fix against it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from filters.resample import normalize_log_weights
from rho_track.geo import wrap_yaw, yaw_difference

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Estimate:
    """A filter's posterior summary: a pose with its uncertainty (one mode of one volume
    is a ``VolumeMode``)."""

    pose: F64  # [3] (x_m, y_m, yaw_deg)
    covariance: F64  # [3 x 3], order (x_m, y_m, yaw_deg)
    mass: float = 1.0  # posterior probability of the mode it summarizes


def _weighted_cov(poses: F64, w: F64, mean: F64) -> F64:
    d = np.column_stack([poses[:, :2] - mean[:2], yaw_difference(poses[:, 2], mean[2])])
    return np.asarray((d * w[:, None]).T @ d)


def _circular_mean(yaw: F64, w: F64) -> float:
    r = np.radians(yaw)
    return float(wrap_yaw(np.degrees(np.arctan2(w @ np.sin(r), w @ np.cos(r)))))


def posterior_mean(particles: ArrayLike, log_w: ArrayLike) -> Estimate:
    """Weighted mean (circular in yaw) and covariance of all particles."""
    p = np.asarray(particles, np.float64)
    w = np.exp(normalize_log_weights(log_w))
    mean = np.array([w @ p[:, 0], w @ p[:, 1], _circular_mean(p[:, 2], w)])
    return Estimate(mean, _weighted_cov(p, w, mean), 1.0)


def dominant_mode(particles: ArrayLike, log_w: ArrayLike, radius_m: float = 5.0) -> Estimate:
    """The heaviest mode: the position cell (side ``radius_m``) with the most weight, a few
    mean-shift steps within ``radius_m``, then the heaviest yaw sector (+-45 deg around the
    peak of a 10 deg histogram) of the particles there: its weighted mean is the pose, the
    weight there the mass. The covariance is the spread about that pose of the sector's
    particles within a window wide enough to hold the mode (``_mode_spread``): measured
    within ``radius_m`` alone, a cloud wider than the window reported at most
    ``radius_m / 2`` per axis whatever its spread (a cloud of 10 m sd: 2.5 m), and a
    filter predicting without volumes for 60 frames published 2.5 m throughout."""
    p = np.asarray(particles, np.float64)
    w = np.exp(normalize_log_weights(log_w))
    x, y, yaw = (np.ascontiguousarray(p[:, i]) for i in range(3))
    ix = np.floor((x - x.min()) * (1.0 / radius_m)).astype(np.intp)
    iy = np.floor((y - y.min()) * (1.0 / radius_m)).astype(np.intp)
    key = ix * (int(iy.max()) + 1) + iy
    wm = np.where(key == int(np.argmax(np.bincount(key, w))), w, 0.0)
    for _ in range(3):
        s = wm.sum()
        cx, cy = (wm @ x) / s, (wm @ y) / s
        wm = np.where((x - cx) ** 2 + (y - cy) ** 2 <= radius_m**2, w, 0.0)
    hist = np.bincount(np.floor(yaw * 0.1).astype(np.intp) % 36, wm, minlength=36)
    smooth = 2 * hist + np.roll(hist, 1) + np.roll(hist, -1)
    peak = (int(np.argmax(smooth)) + 0.5) * 10.0
    dev = yaw_difference(yaw, peak)
    in_sector = np.abs(dev) <= 45.0
    ws = np.where(in_sector, wm, 0.0)
    mass = float(ws.sum())
    wn = ws / mass
    mean = np.array([wn @ x, wn @ y, _circular_mean(yaw, wn)])
    d = np.column_stack([x - mean[0], y - mean[1], dev - float(yaw_difference(mean[2], peak))])
    return Estimate(mean, _mode_spread(d, np.where(in_sector, w, 0.0), radius_m), mass)


def _mode_spread(d: F64, w: F64, radius_m: float, n_sigma: float = 3.0) -> F64:
    """The weighted second moment of the offsets ``d [N x 3]`` from a mode's pose, over a
    window that holds the mode: starting at ``radius_m``, doubled while the position sd
    found within it exceeds ``radius / n_sigma`` (the window is cutting the mode off), up
    to the whole set. A mode narrower than ``radius_m / n_sigma`` keeps its window; its
    neighbours farther away than the window stay out."""
    r2 = np.einsum("ni,ni->n", d[:, :2], d[:, :2])
    farthest = float(r2[w > 0].max())  # a window this wide (squared) holds them all
    radius = radius_m
    while True:
        wi = np.where(r2 <= radius**2, w, 0.0)
        cov = (d * (wi / wi.sum())[:, None]).T @ d
        sd = float(np.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0)))
        if n_sigma * sd <= radius or farthest <= radius**2:
            return np.asarray(cov)
        radius *= 2.0


def prediction_estimate(
    particles: ArrayLike, log_w: ArrayLike, radius_m: float = 5.0, min_mass: float = 0.5
) -> Estimate:
    """Where the next tile goes and what the GPS gate tests against: the dominant mode
    when it holds at least ``min_mass`` of the weight, else the weighted mean and
    covariance of all particles (their cover). A diffuse prediction (no odometry and no
    speed yet: speeds up to 15 m/s along the heading, a line of particles 50 m long) has a
    dominant mode of a few metres holding a fifth of the weight; a tile sized by that
    mode's covariance misses the camera, and the gate, testing the fix against it,
    rejects the fix that would have found it (measured on the 16-frame test walk without
    odometry: filtered 48 m off at frame 1, lost for five frames)."""
    mode = dominant_mode(particles, log_w, radius_m)
    if mode.mass >= min_mass:
        return mode
    return posterior_mean(particles, log_w)


def suggest_tile(
    estimate: Estimate,
    n_sigma: float = 3.0,
    min_half_size_m: float = 16.0,
    max_half_size_m: float = 64.0,
    margin_m: float = 4.0,
) -> tuple[tuple[float, float], float]:
    """Where the next tile goes: centred on the predicted position, half-size
    ``n_sigma`` times the largest position std plus a margin, clamped to [min, max]."""
    sd = float(np.sqrt(max(np.linalg.eigvalsh(estimate.covariance[:2, :2]).max(), 0.0)))
    half = float(np.clip(n_sigma * sd + margin_m, min_half_size_m, max_half_size_m))
    return (float(estimate.pose[0]), float(estimate.pose[1])), half


def gps_nis(estimate: Estimate, fix_xy: ArrayLike, fix_cov: ArrayLike) -> float:
    """Normalized innovation squared of a GPS fix against a prediction:
    ``d^T (P + R)^-1 d`` with ``P`` the prediction's position covariance and ``R`` the
    fix's; chi-square with 2 degrees of freedom when both are honest (13.8 at 0.999)."""
    d = np.asarray(fix_xy, np.float64)[:2] - estimate.pose[:2]
    s = estimate.covariance[:2, :2] + np.asarray(fix_cov, np.float64)[:2, :2]
    return float(d @ np.linalg.solve(s, d))
