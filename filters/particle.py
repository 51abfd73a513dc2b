"""Particle filter over (x_m, y_m, yaw_deg) in the log's ENU frame.

Pure functions first (filterpy style), a thin stateful ``ParticleFilter`` on top.
One frame is: ``predict(odometry increment)`` -> centre the next tile on the returned
prediction (``suggest_tile``) -> ``update(VolumeLikelihood, gps)``.

- init: the GPS prior (its covariance, uniform yaw) mixed with samples drawn from the
  first volume; importance weights ``prior / proposal`` keep the mixture exact, so the
  first update multiplies the prior by the volume once;
  The GPS prior's std is floored at ``init_gps_sigma_m`` (15 m): a real fix can be
  biased by 5-10 m for minutes, and a prior as narrow as its reported covariance keeps the
  particles off the true pose (slow lock);
- predict: each particle moves by its own noisy copy of the odometry increment
  (``filters.motion``: scale error + heading noise); without odometry, by its own speed
  and turn rate (``filters.motion.VelocityNoise``: every particle carries a velocity,
  a random walk that the volumes select, initialized from the GPS displacement when the
  caller gives it). With odometry the velocities follow the increments, so a log whose
  odometry drops out goes on at the right speed. Each particle also carries a scale
  factor of the odometry (VO and wheel odometry err by a scale that lasts the whole
  sequence, which independent per-step noise cannot model): the volumes select it, so the
  track does not fall behind or run ahead of the camera along the road;
- update: log-domain weights, likelihood from the volume (trilinear, robust floor) and,
  optionally, a weak robust GPS term (the caller gates fixes first: ``gps_nis``);
  systematic resampling when the effective sample size falls below a fraction of N;
- recovery (augmented MCL, Thrun et al., Probabilistic Robotics 8.3.5): short- and
  long-term averages of how well the particles explain the volume (the mean likelihood
  relative to a uniform volume); ``1 - fast / slow`` of the particles (at least
  ``inject_fraction``, at most ``inject_max``) are replaced by volume samples before the
  update, so a filter that stops explaining the images re-seeds from them. After an
  odometry step the injected samples stand for that share of the prior, spread uniformly
  over the tile: their importance weight is uniform / sampling density, so a confident
  peak elsewhere in one volume does not pull a filter whose prediction the volume
  explains, while evidence that persists over frames (a kidnapping) still wins (at the
  average prior weight, as before, bench_faults Helsinki clean with tiny_v3 epoch 14
  had filtered PR@5m 85.8: the filter followed the per-frame volumes 27 m back along a
  street; 100 with the weight). After a constant-velocity step (no odometry) they keep
  the average weight: that guess is no prediction to hold against the images
  (no-odometry case, filtered PR@5m 76.7 with the uniform weight, 85.0 without);
- evidence: ``log_ml`` is the log marginal likelihood of the last update on the volume's
  unnormalized score (``VolumeLikelihood.log_score``), comparable between filters whose
  tiles differ (the relocalization test of ``rho_track.pipeline.sequential``);
- estimate: the dominant mode's weighted mean (circular yaw mean) and covariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from filters.likelihood import VolumeLikelihood, gps_log_likelihood, logsumexp
from filters.motion import (
    OdometryNoise,
    VelocityNoise,
    initial_velocities,
    propagate_velocity,
    sample_increments,
)
from rho_track.config import override
from rho_track.errors import ConfigError
from rho_track.geo import compose, wrap_yaw, yaw_difference

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ParticleFilterConfig:
    num_particles: int = 5000
    init_volume_fraction: float = 0.5  # share of the initial particles drawn from the volume
    resample_ess_fraction: float = 0.5  # resample when ESS < this * N
    inject_fraction: float = 0.01  # least share replaced by volume samples per update
    inject_max: float = 0.3  # most share (augmented MCL)
    aug_alpha_slow: float = 0.05  # long-term average rate of the volume fit
    aug_alpha_fast: float = 0.5  # short-term average rate
    init_gps_sigma_m: float = 15.0  # floor on the initial GPS prior's std
    mode_radius_m: float = 5.0  # radius of the dominant mode's cluster
    prediction_mode_mass: float = 0.5  # a weaker dominant mode: predict all particles' cover
    gps_inflation: float = 2.0  # GPS std multiplier: a weak likelihood
    gps_outlier_prob: float = 0.05  # mass of the GPS outlier component
    gps_outlier_radius_m: float = 200.0  # extent of the GPS outlier component
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    velocity: VelocityNoise = field(default_factory=VelocityNoise)  # without odometry
    odometry_scale_sigma: float = 0.05  # prior std of each particle's odometry scale factor
    odometry_scale_walk: float = 0.002  # its random walk per increment


PRESETS: dict[str, ParticleFilterConfig] = {
    "default": ParticleFilterConfig(),
    "fast": ParticleFilterConfig(num_particles=2000),
    "accurate": ParticleFilterConfig(num_particles=20000),
}


def particle_config(preset: str = "default", **overrides: object) -> ParticleFilterConfig:
    """A named preset with ``key=value`` overrides; unknown names raise ConfigError."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown particle filter preset {preset!r} (known: {sorted(PRESETS)})")
    return override(PRESETS[preset], **overrides)


@dataclass(frozen=True)
class Estimate:
    """A filter's posterior summary: a pose with its uncertainty (one mode of one volume
    is a ``VolumeMode``)."""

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


def course_log_likelihood(
    yaw_deg: ArrayLike, course_deg: float, sd_deg: float, outlier: float = 0.05
) -> F64:
    """Log-likelihood of a measured course (direction of travel, compass degrees) for
    headings ``yaw_deg``: a wrapped Gaussian of ``sd_deg`` around the heading mixed with a
    uniform outlier share (a camera turned on its mount, a GPS course from a turn), so one
    wrong course costs at most ``-log(outlier)`` nats against the right heading."""
    d = yaw_difference(np.asarray(yaw_deg, np.float64), course_deg)
    sd = max(float(sd_deg), 1e-3)
    g = np.exp(-0.5 * (d / sd) ** 2) / (sd * np.sqrt(2.0 * np.pi))
    return np.log((1.0 - outlier) * g + outlier / 360.0)


def gps_nis(estimate: Estimate, fix_xy: ArrayLike, fix_cov: ArrayLike) -> float:
    """Normalized innovation squared of a GPS fix against a prediction:
    ``d^T (P + R)^-1 d`` with ``P`` the prediction's position covariance and ``R`` the
    fix's; chi-square with 2 degrees of freedom when both are honest (13.8 at 0.999)."""
    d = np.asarray(fix_xy, np.float64)[:2] - estimate.pose[:2]
    s = estimate.covariance[:2, :2] + np.asarray(fix_cov, np.float64)[:2, :2]
    return float(d @ np.linalg.solve(s, d))


def _uniform_over_sampler(lik: VolumeLikelihood, poses: F64) -> F64:
    """``log(uniform / q)`` at ``poses`` drawn by ``lik.sample`` (density ``q``), the
    uniform over ``lik``'s tile (all cells, all yaws)."""
    log_u = -float(np.log(lik.volume.size * lik.cell_volume))
    return log_u - lik.sample_log_density(poses)


# ---------------------------------------------------------------- stateful wrapper


class ParticleFilter:
    """Thin stateful wrapper: ``initialize`` once, then ``predict`` / ``update`` per frame."""

    def __init__(self, config: ParticleFilterConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.particles: F64 = np.zeros((0, 3))  # [N x 3] (x_m, y_m, yaw_deg)
        self.velocity: F64 = np.zeros((0, 2))  # [N x 2] (speed_mps, turn_dps)
        self.scale: F64 = np.ones(0)  # [N] each particle's odometry scale factor
        self.log_weights: F64 = np.zeros(0)  # [N], normalized
        self.resampled = False  # whether the last update resampled
        self.log_ml: float | None = None  # log marginal likelihood of the last update
        self.injected = 0  # particles replaced by volume samples in the last update
        self._w_slow: float | None = None
        self._w_fast: float | None = None
        self._velocity_from_hint = False
        self._odometry_step = False  # whether the last prediction had odometry

    @property
    def initialized(self) -> bool:
        return len(self.particles) > 0

    def initialize(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
        speed_hint_mps: float | None = None,
    ) -> None:
        """Draw the prior; the first frame's volume is applied by ``update`` afterwards."""
        c = self.config
        cov = None
        if gps_xy is not None:
            cov = np.asarray(gps_cov, np.float64)[:2, :2]
            ev, vec = np.linalg.eigh(0.5 * (cov + cov.T))
            cov = (vec * np.maximum(ev, c.init_gps_sigma_m**2)) @ vec.T
        self.particles, self.log_weights = initial_particles(
            c.num_particles, self.rng, likelihood, gps_xy, cov, c.init_volume_fraction
        )
        n = len(self.particles)
        self.velocity = initial_velocities(n, c.velocity, self.rng, speed_hint_mps)
        self.scale = 1.0 + c.odometry_scale_sigma * self.rng.standard_normal(n)
        self._velocity_from_hint = speed_hint_mps is not None
        self._w_slow = self._w_fast = None
        self.log_ml = None

    def predict(
        self,
        delta: ArrayLike | None,
        dt_s: float | None = None,
        speed: tuple[float, float] | None = None,
        course: tuple[float, float] | None = None,
    ) -> Estimate:
        """Move the particles by the odometry increment ``[3] (forward_m, left_m,
        dyaw_deg)``, or without it (``None``) by each particle's velocity over ``dt_s``
        seconds (1 s when unknown). ``speed`` ``(mean_mps, sd_mps)``, a speed measured
        from GPS displacement, is a soft measurement on the particles' speeds (without
        odometry; the first one also re-draws half of the speeds around it). ``course``
        ``(deg, sd_deg)``, the direction of that displacement, is a soft measurement on
        their headings (``course_log_likelihood``): the velocity model moves each particle
        forward along its heading, so a particle turned against the motion cannot follow
        it. Returns the prediction (``prediction_estimate``: the dominant mode, or the
        particles' cover when that mode is weak), where the next tile goes."""
        c = self.config
        dt = float(dt_s) if dt_s is not None and dt_s > 0 else 1.0
        if delta is None:
            if speed is not None and not self._velocity_from_hint:
                n = len(self.particles)
                hinted = initial_velocities(n, c.velocity, self.rng, speed[0])
                half = n // 2
                pick = self.rng.choice(n, half, replace=False)
                self.velocity = self.velocity.copy()
                self.velocity[pick, 0] = hinted[:half, 0]
                self._velocity_from_hint = True
            if speed is not None:
                z = (self.velocity[:, 0] - speed[0]) / max(speed[1], 1e-3)
                self.log_weights = normalize_log_weights(self.log_weights - 0.5 * z * z)
            if course is not None:
                ll = course_log_likelihood(self.particles[:, 2], *course)
                self.log_weights = normalize_log_weights(self.log_weights + ll)
            self.particles, self.velocity = propagate_velocity(
                self.particles, self.velocity, dt, c.velocity, self.rng
            )
        self._odometry_step = delta is not None
        if delta is not None:
            d = np.asarray(delta, np.float64)
            n = len(self.particles)
            inc = sample_increments(d, n, c.odometry, self.rng)
            self.scale = self.scale + c.odometry_scale_walk * self.rng.standard_normal(n)
            inc[:, :2] *= self.scale[:, None]
            self.particles = compose(self.particles, inc)
            self.velocity = np.column_stack([np.hypot(inc[:, 0], inc[:, 1]) / dt, inc[:, 2] / dt])
        return prediction_estimate(
            self.particles, self.log_weights, c.mode_radius_m, c.prediction_mode_mass
        )

    def _inject_rate(self, likelihood: VolumeLikelihood, ll: F64) -> float:
        """Augmented MCL: update the averages of the volume fit, return the share to inject."""
        c = self.config
        lml = logsumexp(self.log_weights + ll)
        self.log_ml = lml + likelihood.offset
        n_cells = likelihood.volume.size
        w_avg = float(np.exp(min(lml + np.log(n_cells), 700.0)))  # 1 = as good as uniform
        if self._w_slow is None or self._w_fast is None:
            self._w_slow = self._w_fast = w_avg
        else:
            self._w_slow += c.aug_alpha_slow * (w_avg - self._w_slow)
            self._w_fast += c.aug_alpha_fast * (w_avg - self._w_fast)
        rate = 1.0 - self._w_fast / max(self._w_slow, 1e-300)
        return float(np.clip(rate, c.inject_fraction, c.inject_max))

    def update(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
        proposal: VolumeLikelihood | None = None,
    ) -> Estimate:
        """Weight by the volume (after injecting volume samples) and the optional weak
        GPS fix; resample when the ESS is low. ``proposal``, another volume of the same
        frame (the GPS tile's), provides half of the injected samples; they are weighed
        by ``likelihood`` like all others. Returns the estimate."""
        c = self.config
        n = len(self.particles)
        log_w = self.log_weights
        self.injected = 0
        self.log_ml = None
        if likelihood is not None:
            ll = likelihood.log_likelihood(self.particles)
            m = round(self._inject_rate(likelihood, ll) * n)
            if m:
                idx = self.rng.choice(n, m, replace=False)
                self.particles = self.particles.copy()
                k = m // 2 if proposal is not None else 0
                self.particles[idx[k:]] = likelihood.sample(m - k, self.rng)
                if k:
                    assert proposal is not None
                    self.particles[idx[:k]] = proposal.sample(k, self.rng)
                self.velocity = self.velocity.copy()
                donors = self.rng.integers(0, n, m)
                self.velocity[idx] = self.velocity[donors]
                self.scale = self.scale.copy()
                self.scale[idx] = self.scale[donors]
                log_w = log_w.copy()
                log_w[idx] = -np.log(n)
                if getattr(self, "_odometry_step", False):  # (a state pickled before it)
                    # the injected samples stand for the prior's "lost" share m / n, uniform
                    # over the tile: importance weight uniform / sampling density
                    log_w[idx[k:]] += _uniform_over_sampler(likelihood, self.particles[idx[k:]])
                    if k:
                        assert proposal is not None
                        log_w[idx[:k]] += _uniform_over_sampler(proposal, self.particles[idx[:k]])
                ll = ll.copy()
                ll[idx] = likelihood.log_likelihood(self.particles[idx])
                self.injected = m
            log_w = log_w + ll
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
            self.velocity = self.velocity[idx]
            self.scale = self.scale[idx]
            self.log_weights = np.full(n, -np.log(n))
        return self.estimate()

    def estimate(self) -> Estimate:
        """The dominant mode's weighted mean and covariance."""
        return dominant_mode(self.particles, self.log_weights, self.config.mode_radius_m)

    def mean(self) -> Estimate:
        """The weighted mean of all particles (for unimodal posteriors)."""
        return posterior_mean(self.particles, self.log_weights)

    def mean_velocity(self) -> F64:
        """The weighted mean ``[2] (speed_mps, turn_dps)`` of the particles."""
        w = np.exp(self.log_weights)
        return np.asarray(w @ self.velocity)

    def velocity_increment(self, dt_s: float) -> F64:
        """``[3]`` the increment of the particles' mean velocity over ``dt_s`` (the
        smoother's motion link on a frame without odometry)."""
        v, w = self.mean_velocity()
        return np.array([v * dt_s, 0.0, w * dt_s])

    def odometry_scale(self) -> float:
        """The filter's estimate of the odometry's scale factor (``mean_odometry_scale``)."""
        return self.mean_odometry_scale()

    def sample_poses(self, n: int) -> F64 | None:
        """``n`` particles drawn by weight (systematic, with a fixed offset: drawing them
        does not touch the filter's random stream, so writing /rho/particles does not
        change the estimates)."""
        if not self.initialized:
            return None
        w = np.exp(self.log_weights)
        cdf = np.cumsum(w / w.sum())
        cdf[-1] = 1.0
        idx = np.searchsorted(cdf, (np.arange(len(w)) + 0.5) / len(w))
        step = max(1, len(idx) // n)
        return np.asarray(self.particles[idx[::step][:n]])

    def mean_odometry_scale(self) -> float:
        """The weighted mean of the particles' odometry scale factors (1 before any
        odometry has been seen)."""
        if len(self.scale) == 0:
            return 1.0
        return float(np.exp(self.log_weights) @ self.scale)
