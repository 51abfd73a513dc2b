"""Particle filter over (x_m, y_m, yaw_deg) in the log's ENU frame.

Pure functions first (filterpy style), a thin stateful ``ParticleFilter`` on top.
One frame is: ``predict(odometry increment)`` -> centre the next tile on the returned
prediction (``suggest_tile``) -> ``update(VolumeLikelihood, gps)``.

- init: the GPS prior (its covariance, uniform yaw) mixed with samples drawn from the
  first volume; importance weights ``prior / proposal`` keep the mixture exact, so the
  first update multiplies the prior by the volume once;
- predict: each particle moves by its own noisy copy of the increment
  (``filters.motion``: scale error + heading noise); without odometry, by the last
  increment with inflated noise (constant velocity);
- update: log-domain weights, likelihood from the volume (trilinear, robust floor) and,
  optionally, a weak robust GPS term; systematic resampling when the effective sample
  size falls below a fraction of N;
- recovery: before each update a few percent of the particles are replaced by samples
  of the current volume (at the mean weight), so a wrong lock is left within frames;
- estimate: the dominant mode's weighted mean (circular yaw mean) and covariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.errors import ConfigError
from rho_track.geo import wrap_yaw, yaw_difference

from ._config import with_overrides
from .likelihood import VolumeLikelihood, gps_log_likelihood
from .motion import OdometryNoise, propagate, scaled_noise

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ParticleFilterConfig:
    num_particles: int = 5000
    init_volume_fraction: float = 0.5  # share of the initial particles drawn from the volume
    resample_ess_fraction: float = 0.5  # resample when ESS < this * N
    inject_fraction: float = 0.03  # share replaced by volume samples before each update
    mode_radius_m: float = 5.0  # radius of the dominant mode's cluster
    gps_inflation: float = 2.0  # GPS std multiplier: a weak likelihood
    gps_outlier_prob: float = 0.05  # mass of the GPS outlier component
    gps_outlier_radius_m: float = 200.0  # extent of the GPS outlier component
    no_odometry_inflation: float = 3.0  # noise std multiplier of the constant-velocity step
    odometry: OdometryNoise = field(default_factory=OdometryNoise)


PRESETS: dict[str, ParticleFilterConfig] = {
    "default": ParticleFilterConfig(),
    "fast": ParticleFilterConfig(num_particles=2000),
    "accurate": ParticleFilterConfig(num_particles=20000),
}


def particle_config(preset: str = "default", **overrides: object) -> ParticleFilterConfig:
    """A named preset with ``key=value`` overrides; unknown names raise ConfigError."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown particle filter preset {preset!r} (known: {sorted(PRESETS)})")
    return with_overrides(PRESETS[preset], **overrides)


@dataclass(frozen=True)
class Estimate:
    """A pose estimate with its uncertainty."""

    pose: F64  # [3] (x_m, y_m, yaw_deg)
    covariance: F64  # [3 x 3], order (x_m, y_m, yaw_deg)
    mass: float = 1.0  # posterior probability of the mode it summarizes


# ---------------------------------------------------------------- functional core


def normalize_log_weights(log_w: ArrayLike) -> F64:
    """Log weights shifted so that their exponentials sum to 1 (NaN -> -inf)."""
    lw = np.nan_to_num(np.asarray(log_w, np.float64), nan=-np.inf, posinf=-np.inf)
    m = float(np.max(lw))
    if not np.isfinite(m):
        return np.full(lw.shape, -np.log(len(lw)))
    return lw - (m + np.log(np.sum(np.exp(lw - m))))


def effective_sample_size(log_w: ArrayLike) -> float:
    """Kish's ESS ``1 / sum(w^2)`` of normalized log weights."""
    w = np.exp(normalize_log_weights(log_w))
    return float(1.0 / np.sum(w * w))


def systematic_indices(weights: ArrayLike, offset: float) -> NDArray[np.intp]:
    """filterpy's ``systematic_resample`` with its random offset in [0, 1) given:
    positions ``(offset + arange(N)) / N`` searched in the cumulative sum of the
    weights. The weights are normalized (negative or non-finite ones count as 0, all-zero
    becomes uniform) and the cumulative sum is pinned to exactly 1, so unlike filterpy it
    never raises IndexError on weights that do not sum to 1. Vectorized (filterpy loops in
    Python: 3 ms for 10,000 particles)."""
    w = np.asarray(weights, np.float64).reshape(-1)
    n = len(w)
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    total = float(w.sum())
    if not total > 0 or not np.isfinite(total):
        w, total = np.ones(n), float(n)
    cumulative = np.cumsum(w / total)
    cumulative[-1] = 1.0
    positions = (offset + np.arange(n)) / n
    return np.minimum(np.searchsorted(cumulative, positions, side="right"), n - 1)


def systematic_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """Systematic resampling indices ``[N]``, the random offset drawn from ``rng``."""
    return systematic_indices(weights, float(rng.random()))


def initial_particles(
    n: int,
    rng: np.random.Generator,
    likelihood: VolumeLikelihood | None = None,
    gps_xy: ArrayLike | None = None,
    gps_cov: ArrayLike | None = None,
    volume_fraction: float = 0.5,
) -> tuple[F64, F64]:
    """Particles ``[n x 3]`` and normalized log weights ``[n]`` representing the prior
    (the GPS Gaussian with uniform yaw, or uniform without GPS), drawn from the mixture
    of that prior and the volume; the weights are prior / proposal."""
    if likelihood is None and gps_xy is None:
        raise ValueError("initial_particles needs a volume or a GPS fix")
    has_gps = gps_xy is not None
    if likelihood is None:
        alpha = 0.0
    elif not has_gps:
        alpha = 1.0
    else:
        alpha = volume_fraction
    n_vol = round(n * alpha)
    parts = []
    if n_vol:
        assert likelihood is not None
        parts.append(likelihood.sample(n_vol, rng))
    if n - n_vol:
        mean = np.asarray(gps_xy, np.float64)
        cov = np.asarray(gps_cov, np.float64)[:2, :2]
        xy = rng.multivariate_normal(mean, cov, n - n_vol, method="cholesky")
        parts.append(np.column_stack([xy, rng.uniform(0.0, 360.0, n - n_vol)]))
    particles = np.concatenate(parts)
    if not has_gps:
        assert likelihood is not None
        return particles, normalize_log_weights(-likelihood.sample_log_density(particles))
    mean = np.asarray(gps_xy, np.float64)
    cov = np.asarray(gps_cov, np.float64)[:2, :2]
    d = particles[:, :2] - mean
    m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    log_prior = -0.5 * m2 - np.log(2 * np.pi * 360.0) - 0.5 * np.log(np.linalg.det(cov))
    if likelihood is None or alpha == 0.0:
        return particles, normalize_log_weights(np.zeros(n))
    log_q = np.logaddexp(
        np.log1p(-alpha) + log_prior, np.log(alpha) + likelihood.sample_log_density(particles)
    )
    return particles, normalize_log_weights(log_prior - log_q)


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
    peak of a 10 deg histogram) of the particles there."""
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
    ws = np.where(np.abs(dev) <= 45.0, wm, 0.0)
    mass = float(ws.sum())
    wn = ws / mass
    mean = np.array([wn @ x, wn @ y, _circular_mean(yaw, wn)])
    d = np.column_stack([x - mean[0], y - mean[1], dev - float(yaw_difference(mean[2], peak))])
    return Estimate(mean, (d * wn[:, None]).T @ d, mass)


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


# ---------------------------------------------------------------- stateful wrapper


class ParticleFilter:
    """Thin stateful wrapper: ``initialize`` once, then ``predict`` / ``update`` per frame."""

    def __init__(self, config: ParticleFilterConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.particles: F64 = np.zeros((0, 3))  # [N x 3] (x_m, y_m, yaw_deg)
        self.log_weights: F64 = np.zeros(0)  # [N], normalized
        self.resampled = False  # whether the last update resampled
        self._last_delta: F64 | None = None

    @property
    def initialized(self) -> bool:
        return len(self.particles) > 0

    def initialize(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
    ) -> None:
        """Draw the prior; the first frame's volume is applied by ``update`` afterwards."""
        self.particles, self.log_weights = initial_particles(
            self.config.num_particles,
            self.rng,
            likelihood,
            gps_xy,
            gps_cov,
            self.config.init_volume_fraction,
        )
        self._last_delta = None

    def predict(self, delta: ArrayLike | None) -> Estimate:
        """Move the particles by the odometry increment ``[3] (forward_m, left_m,
        dyaw_deg)``; ``None`` repeats the last one with inflated noise. Returns the
        prediction (dominant mode), where the next tile should be centred."""
        noise = self.config.odometry
        if delta is None:
            d = self._last_delta if self._last_delta is not None else np.zeros(3)
            noise = scaled_noise(noise, self.config.no_odometry_inflation)
        else:
            d = np.asarray(delta, np.float64)
            self._last_delta = d
        self.particles = propagate(self.particles, d, noise, self.rng)
        return self.estimate()

    def update(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
    ) -> Estimate:
        """Weight by the volume (after injecting volume samples) and the optional weak
        GPS fix; resample when the ESS is low. Returns the estimate."""
        c = self.config
        n = len(self.particles)
        log_w = self.log_weights
        if likelihood is not None:
            m = round(c.inject_fraction * n)
            if m:
                idx = self.rng.choice(n, m, replace=False)
                self.particles = self.particles.copy()
                self.particles[idx] = likelihood.sample(m, self.rng)
                log_w = log_w.copy()
                log_w[idx] = -np.log(n)
            log_w = log_w + likelihood.log_likelihood(self.particles)
        if gps_xy is not None and gps_cov is not None:
            log_w = log_w + gps_log_likelihood(
                self.particles[:, :2],
                gps_xy,
                gps_cov,
                c.gps_inflation,
                c.gps_outlier_prob,
                c.gps_outlier_radius_m,
            )
        self.log_weights = normalize_log_weights(log_w)
        self.resampled = effective_sample_size(self.log_weights) < c.resample_ess_fraction * n
        if self.resampled:
            idx = systematic_resample(np.exp(self.log_weights), self.rng)
            self.particles = self.particles[idx]
            self.log_weights = np.full(n, -np.log(n))
        return self.estimate()

    def estimate(self) -> Estimate:
        """The dominant mode's weighted mean and covariance."""
        return dominant_mode(self.particles, self.log_weights, self.config.mode_radius_m)

    def mean(self) -> Estimate:
        """The weighted mean of all particles (for unimodal posteriors)."""
        return posterior_mean(self.particles, self.log_weights)
