"""Particle filter over (x_m, y_m, yaw_deg) in the log's ENU frame.

Pure functions first (filterpy style: ``filters.resample`` for weights and resampling,
``filters.estimates`` for the posterior summaries), a thin stateful ``ParticleFilter`` on
top. One frame is: ``predict(odometry increment)`` -> centre the next tile on the
returned prediction (``suggest_tile``) -> ``update(VolumeLikelihood, gps)``.

- init: the GPS prior (its covariance, uniform yaw) mixed with samples drawn from the
  first volume; importance weights ``prior / proposal`` keep the mixture exact, so the
  first update multiplies the prior by the volume once. The GPS prior's std is floored at
  ``init_gps_sigma_m`` (15 m): a real fix can be biased by 5-10 m for minutes, and a prior
  as narrow as its reported covariance keeps the particles off the true pose (slow lock).
  At a global search's lock the particles are drawn from its mode's poses instead, so
  the heading the search settled on over many frames is kept;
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
  odometry step the injected samples together stand for ``kidnap_prior`` of the prior
  (however many there are: their number is how widely the tile is searched, not how
  likely a kidnapping is; as the share itself, a few frames whose volumes preferred the
  heading 180 deg away turned the track around), spread uniformly over the tile: their
  importance weight is uniform / sampling density, so a confident peak elsewhere in one
  volume does not pull a filter whose prediction the volume explains, while evidence
  that persists over frames (a kidnapping) still wins (``bench/bench_faults.py``: the
  kidnap cases). After a constant-velocity step (no odometry) of a filter that has had
  GPS fixes they keep the average weight: the fixes weigh them, and the images must be
  free to correct a guess that predicts turns and stops poorly (as 5 % or 30 % of the
  prior they lowered bench_faults' Helsinki no_odom filtered PR@5m from 80.8 to 74.2 and
  76.7; only on the frames without an accepted fix, smoothed 92.5 -> 87.5). A filter
  that never had a fix (the global search's) gives them ``kidnap_prior_velocity`` (5 %):
  with the average weight one volume's peak 9 m away captured a right lock. So does the
  first update after ``initialize``, before any step: given the average weight there too,
  the few samples injected on a feature-poor volume's other peak took the filter of
  bench_faults' Helsinki feature-poor walk at its first frame (filtered PR@5m 100 -> 32.5
  with its gate refusing 70 fixes; 100 again with the share). After either
  step, samples within ``turn_gate_m`` of the prediction headed more than
  ``turn_gate_deg`` away from it are dropped: such a turn is no kidnapping. Particles off
  the filter's tile but on the GPS tile (``update``'s ``proposal``, which provides half of
  the samples) are weighed by that tile's volume, on the filter's scale
  (``VolumeLikelihood.log_likelihood_beside``; ``weigh_on_gps_tile``) on frames whose
  fix passed the gate (the prediction explains it, so the camera may be anywhere the
  fix's tile reaches; a gated fix's tile is the relocalization's to test, by its rules
  against a jump onto a look-alike street: ``rho_track.pipeline.relocalize``). Weighed by the
  floor, the samples of a filter locked on a crossing street 25 m from the camera were
  worth nothing, and it stayed there for 23 frames while the per-frame poses were right
  (bench_faults' feature-poor dashcam walk). Such a sample lies where the prediction
  has next to no mass (its tile spans three of its sd), so it carries the kidnapping
  share after a constant-velocity step with fixes too, not the average weight;
- evidence: ``log_ml`` is the log marginal likelihood of the last update on the volume's
  unnormalized score (``VolumeLikelihood.log_score``), comparable between filters whose
  tiles differ (``rho_track.pipeline.relocalize``);
- estimate: the dominant mode's weighted mean (circular yaw mean) and covariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from filters.estimates import Estimate, dominant_mode, posterior_mean, prediction_estimate
from filters.likelihood import VolumeLikelihood, gps_log_likelihood, logsumexp
from filters.motion import (
    OdometryNoise,
    VelocityNoise,
    course_log_likelihood,
    heading_log_prior,
    initial_velocities,
    propagate_velocity,
    sample_increments,
)
from filters.resample import effective_sample_size, normalize_log_weights, systematic_resample
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.geo import compose, yaw_error

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ParticleFilterConfig:
    num_particles: int = 5000
    init_volume_fraction: float = 0.5  # share of the initial particles drawn from the volume
    resample_ess_fraction: float = 0.5  # resample when ESS < this * N
    inject_fraction: float = 0.01  # least share replaced by volume samples per update
    inject_max: float = 0.3  # most share (augmented MCL)
    # after an odometry step the injected samples together carry this share of the prior
    # (the chance per frame that the camera was carried elsewhere), however many there are
    kidnap_prior: float = 0.01
    # the same after a constant-velocity step (no odometry) of a filter that never had a
    # GPS fix: that model is a weaker prediction (turns, stops), yet one volume's peak
    # 10 m away is no reason to jump there; with fixes the samples keep the average weight
    # (the fixes weigh them)
    kidnap_prior_velocity: float = 0.05
    # an injected sample within turn_gate_m of a tracking prediction (its particles'
    # position sd below that), headed more than turn_gate_deg from it, is dropped (after
    # odometry and constant-velocity steps): such a turn is no kidnapping (0: no gate)
    turn_gate_m: float = 30.0
    turn_gate_deg: float = 60.0
    aug_alpha_slow: float = 0.05  # long-term average rate of the volume fit
    aug_alpha_fast: float = 0.5  # short-term average rate
    init_gps_sigma_m: float = 15.0  # floor on the initial GPS prior's std
    mode_radius_m: float = 5.0  # radius of the dominant mode's cluster
    prediction_mode_mass: float = 0.5  # a weaker dominant mode: predict all particles' cover
    gps_inflation: float = 2.0  # GPS std multiplier: a weak likelihood
    gps_outlier_prob: float = 0.05  # mass of the GPS outlier component
    gps_outlier_radius_m: float = 200.0  # extent of the GPS outlier component
    velocity: VelocityNoise = field(default_factory=VelocityNoise)  # without odometry
    odometry_scale_sigma: float = 0.05  # prior std of each particle's odometry scale factor
    odometry_scale_walk: float = 0.002  # its random walk per increment
    # particles off the filter's tile but on the GPS tile (``update``'s ``proposal``) are
    # weighed by that tile's volume when the frame's fix passed the gate (False: the
    # floor, as if the frame said nothing there)
    weigh_on_gps_tile: bool = True

    def __post_init__(self) -> None:
        check(
            self,
            at_least={"num_particles": 100, "gps_inflation": 1.0},
            fraction=("init_volume_fraction", "resample_ess_fraction", "inject_fraction",
                      "inject_max", "kidnap_prior", "kidnap_prior_velocity", "aug_alpha_slow",
                      "aug_alpha_fast", "prediction_mode_mass", "gps_outlier_prob"),
            positive=("mode_radius_m", "gps_outlier_radius_m", "turn_gate_deg"),
            non_negative=("init_gps_sigma_m", "odometry_scale_sigma", "odometry_scale_walk",
                          "turn_gate_m"),
        )  # fmt: skip
        if self.inject_fraction > self.inject_max:
            raise ConfigError(
                f"ParticleFilterConfig.inject_fraction ({self.inject_fraction}) must not "
                f"exceed inject_max ({self.inject_max})"
            )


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


def _uniform_over_sampler(lik: VolumeLikelihood, poses: F64) -> F64:
    """``log(uniform / q)`` at ``poses`` drawn by ``lik.sample`` (density ``q``), the
    uniform over ``lik``'s tile (all cells, all yaws)."""
    log_u = -float(np.log(lik.volume.size * lik.cell_volume))
    return log_u - lik.sample_log_density(poses)


class ParticleFilter:
    """Thin stateful wrapper: ``initialize`` once, then ``predict`` / ``update`` per frame.
    ``odometry``: the run's odometry noise (``filters.motion.SensorNoise.odometry``)."""

    # the last motion step (set per instance); here for a state saved before it existed
    # (``rho_track.pipeline.resume``), which then takes the first update's rule
    _step: str | None = None

    def __init__(
        self,
        config: ParticleFilterConfig,
        rng: np.random.Generator,
        odometry: OdometryNoise | None = None,
    ) -> None:
        self.config = config
        self.odometry = odometry if odometry is not None else OdometryNoise()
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
        # the last motion step: "odometry", "velocity" (constant velocity), or None (none
        # since the filter started: its first update)
        self._step: str | None = None
        self._had_fix = False  # whether any update had a GPS fix

    @property
    def initialized(self) -> bool:
        return len(self.particles) > 0

    def initialize(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
        speed_hint_mps: float | None = None,
        poses: ArrayLike | None = None,
        heading_prior: ArrayLike | None = None,
    ) -> None:
        """Draw the prior; the first frame's volume is applied by ``update`` afterwards.
        ``poses`` ``[m x 3]``, samples of a belief over the pose (the global search's mode
        at its lock), replace the GPS prior and the volume: the particles are drawn from
        them with equal weights, their headings included. ``heading_prior`` ``[K]``, the
        probability of K equal yaw bins (bin i centred on i * 360 / K deg; the global
        search's heading at its lock), weighs the particles by their heading's bin."""
        c = self.config
        cov = None
        if poses is not None:
            p = np.asarray(poses, np.float64).reshape(-1, 3)
            self.particles = p[self.rng.integers(0, len(p), c.num_particles)]
            self.log_weights = np.full(c.num_particles, -np.log(c.num_particles))
        else:
            if gps_xy is not None:
                cov = np.asarray(gps_cov, np.float64)[:2, :2]
                ev, vec = np.linalg.eigh(0.5 * (cov + cov.T))
                cov = (vec * np.maximum(ev, c.init_gps_sigma_m**2)) @ vec.T
            self.particles, self.log_weights = initial_particles(
                c.num_particles, self.rng, likelihood, gps_xy, cov, c.init_volume_fraction
            )
        if heading_prior is not None:
            self.log_weights = normalize_log_weights(
                self.log_weights + heading_log_prior(self.particles[:, 2], heading_prior)
            )
        n = len(self.particles)
        self.velocity = initial_velocities(n, c.velocity, self.rng, speed_hint_mps)
        self._had_fix = False
        self._step = None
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
        unscaled: ArrayLike | None = None,
    ) -> Estimate:
        """Move the particles by the odometry increment ``[3] (forward_m, left_m,
        dyaw_deg)``, or without it (``None``) by each particle's velocity over ``dt_s``
        seconds (1 s when unknown). ``unscaled`` (with ``delta`` None), an increment of
        unknown length (visual odometry without a scale): its turn replaces the particles'
        turn rates over this step, their speeds still give the length (the velocity
        model's own turn cannot follow a corner taken in a frame or two). ``speed``
        ``(mean_mps, sd_mps)``, a speed measured from GPS displacement, is a soft
        measurement on the particles' speeds (without odometry; the first one also
        re-draws half of the speeds around it). ``course``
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
            if unscaled is not None:
                self.velocity = self.velocity.copy()
                self.velocity[:, 1] = float(np.asarray(unscaled, np.float64)[2]) / dt
            self.particles, self.velocity = propagate_velocity(
                self.particles, self.velocity, dt, c.velocity, self.rng, unscaled is None
            )
        self._step = "odometry" if delta is not None else "velocity"
        if delta is not None:
            d = np.asarray(delta, np.float64)
            n = len(self.particles)
            inc = sample_increments(d, n, self.odometry, self.rng)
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

    def _unseen_turns(self, poses: F64, before: Estimate) -> NDArray[np.bool_]:
        """Which of ``poses`` (injected samples) turn away from the tracking
        prediction ``before`` (``turn_gate_m``, ``turn_gate_deg``): none while the
        prediction is spread wider than ``turn_gate_m``. On straight streets the volumes
        of a panorama can prefer the heading 180 deg away for frames on end; samples
        injected there turned the track around (``bench_global``: walk202, drive300)."""
        c = self.config
        sd = float(np.sqrt(0.5 * np.trace(before.covariance[:2, :2])))
        if c.turn_gate_m <= 0 or sd >= c.turn_gate_m:
            return np.zeros(len(poses), bool)
        near = np.hypot(*(poses[:, :2] - before.pose[:2]).T) < c.turn_gate_m
        turn = yaw_error(poses[:, 2], before.pose[2])
        return near & (turn > c.turn_gate_deg)

    @staticmethod
    def _log_likelihood(
        likelihood: VolumeLikelihood, other: VolumeLikelihood | None, poses: F64
    ) -> F64:
        if other is None:
            return likelihood.log_likelihood(poses)
        return likelihood.log_likelihood_beside(other, poses)

    def update(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
        proposal: VolumeLikelihood | None = None,
    ) -> Estimate:
        """Weight by the volume (after injecting volume samples) and the optional weak
        GPS fix; resample when the ESS is low. ``proposal``, another volume of the same
        frame (the GPS tile's), provides half of the injected samples; with a fix (one
        that passed the caller's gate) it also weighs the particles off ``likelihood``'s
        tile but on its own (``weigh_on_gps_tile``). Returns the estimate."""
        c = self.config
        n = len(self.particles)
        log_w = self.log_weights
        self.injected = 0
        self.log_ml = None
        self._had_fix |= gps_xy is not None
        # off the filter's tile the GPS tile weighs particles only with a fix that passed
        # the gate: a gated fix's tile is the relocalization's to test, by its rules
        beside = proposal if gps_xy is not None and c.weigh_on_gps_tile else None
        if likelihood is not None:
            ll = self._log_likelihood(likelihood, beside, self.particles)
            m = round(self._inject_rate(likelihood, ll) * n)
            if m:
                before = posterior_mean(self.particles, log_w)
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
                if self._step != "velocity" or not self._had_fix:
                    # together the kidnap_prior share of the prior (kidnap_prior_velocity
                    # after a constant-velocity step, and on the first update, before any
                    # step), uniform over the tile: importance weight uniform / sampling
                    # density
                    odometry = self._step == "odometry"
                    share = c.kidnap_prior if odometry else c.kidnap_prior_velocity
                    log_w[idx] = np.log(share / m)
                    log_w[idx[k:]] += _uniform_over_sampler(likelihood, self.particles[idx[k:]])
                    if k:
                        assert proposal is not None
                        log_w[idx[:k]] += _uniform_over_sampler(proposal, self.particles[idx[:k]])
                else:  # a constant-velocity step of a filter with fixes: they weigh them
                    log_w[idx] = -np.log(n)
                    if k and beside is not None:
                        # ... where the prediction has mass (its tile); a GPS-tile sample
                        # off it is a kidnapping, as after an odometry step
                        g = idx[:k][~likelihood.contains(self.particles[idx[:k]])]
                        log_w[g] = np.log(c.kidnap_prior_velocity / m)
                        log_w[g] += _uniform_over_sampler(beside, self.particles[g])
                # a turn that neither the odometry nor the velocity model predicts
                log_w[idx[self._unseen_turns(self.particles[idx], before)]] = -np.inf
                ll = ll.copy()
                ll[idx] = self._log_likelihood(likelihood, beside, self.particles[idx])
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

    def odometry_scale_belief(self) -> tuple[float, float]:
        """The weighted mean and std of the particles' odometry scale factors ((1, 0)
        before the filter starts)."""
        if len(self.scale) == 0:
            return 1.0, 0.0
        m = self.mean_odometry_scale()
        w = np.exp(self.log_weights)
        return m, float(np.sqrt(w @ (self.scale - m) ** 2 / w.sum()))

    def adopt_odometry_scale(self, mean: float, sd: float) -> None:
        """Redraw the particles' odometry scale factors from N(``mean``, ``sd``): the
        scale is the sensor's, so a filter started anew on another place (the GPS
        hypothesis) takes what the filter before it learned instead of the prior."""
        self.scale = mean + sd * self.rng.standard_normal(len(self.particles))

    def mean_odometry_scale(self) -> float:
        """The weighted mean of the particles' odometry scale factors (1 before any
        odometry has been seen)."""
        if len(self.scale) == 0:
            return 1.0
        return float(np.exp(self.log_weights) @ self.scale)
