"""Odometry noise model shared by the particle filter, the grid filter and the smoother.

An odometry increment is ``[3] (forward_m, left_m, dyaw_deg)`` between two consecutive
odometry poses (``rho_track.geo.between``), in the first pose's body frame, ``dyaw``
clockwise-positive. Wheel or visual odometry errs mostly by a *scale* error on the
distance travelled and by *heading* noise that grows with distance and turning, so the
true increment is modelled as

    forward' = s * forward + n_f,   left' = s * left + n_l,   s ~ N(1, sigma_scale^2)
    dyaw'    = dyaw * (1 + n_r) + n_y,   n_r ~ N(0, sigma_turn_scale^2),
    n_y ~ N(0, (sigma_yaw_deg + sigma_yaw_per_m_deg * |d|)^2),  n_f, n_l ~ N(0, sigma_xy_m^2)

with ``|d|`` the distance of the increment. The position part uses the heading of the
first pose; the heading noise acts after it (so it bends the *next* increments, which is
how heading error turns into position drift). The same model gives the sampler of the
particle filter, the blur of the grid filter and the BetweenFactor covariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.config import check
from rho_track.geo import compose, yaw_difference

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class OdometryNoise:
    """How odometry errs, per increment (see the module docstring)."""

    sigma_scale: float = 0.05  # relative std of the travelled distance (shared fwd/left)
    sigma_xy_m: float = 0.05  # additive std on forward and left, metres
    sigma_yaw_deg: float = 0.5  # additive heading std per increment, degrees
    sigma_yaw_per_m_deg: float = 0.3  # heading std growing with distance, degrees per metre
    sigma_turn_scale: float = 0.05  # relative std of the turn angle

    def __post_init__(self) -> None:
        check(self, non_negative=[f.name for f in fields(self)])


def increment_covariance(delta: ArrayLike, noise: OdometryNoise) -> F64:
    """Covariance ``[3 x 3]`` of the true increment around the measured ``delta``
    ``[3] (forward_m, left_m, dyaw_deg)``, order (forward, left, dyaw_deg)."""
    f, lft, dyaw = (float(v) for v in np.asarray(delta, np.float64))
    dist = float(np.hypot(f, lft))
    s2 = noise.sigma_scale**2
    xy2 = noise.sigma_xy_m**2
    yaw_sd = noise.sigma_yaw_deg + noise.sigma_yaw_per_m_deg * dist
    cov = np.array(
        [
            [s2 * f * f + xy2, s2 * f * lft, 0.0],
            [s2 * f * lft, s2 * lft * lft + xy2, 0.0],
            [0.0, 0.0, (noise.sigma_turn_scale * dyaw) ** 2 + yaw_sd**2],
        ]
    )
    return cov


def sample_increments(
    delta: ArrayLike, n: int, noise: OdometryNoise, rng: np.random.Generator
) -> F64:
    """``n`` samples ``[n x 3]`` of the true increment given the measured ``delta``."""
    f, lft, dyaw = (float(v) for v in np.asarray(delta, np.float64))
    dist = float(np.hypot(f, lft))
    z = rng.standard_normal((4, n))
    s = 1.0 + noise.sigma_scale * z[0]
    out = np.empty((n, 3))
    out[:, 0] = s * f + noise.sigma_xy_m * z[1]
    out[:, 1] = s * lft + noise.sigma_xy_m * z[2]
    yaw_sd = noise.sigma_yaw_deg + noise.sigma_yaw_per_m_deg * dist
    turn = rng.standard_normal(n) if noise.sigma_turn_scale > 0 else 0.0
    out[:, 2] = dyaw * (1.0 + noise.sigma_turn_scale * turn) + yaw_sd * z[3]
    return out


def propagate(
    poses: ArrayLike, delta: ArrayLike, noise: OdometryNoise, rng: np.random.Generator
) -> F64:
    """Move each pose ``[N x 3] (x_m, y_m, yaw_deg)`` by its own noisy copy of ``delta``."""
    p = np.asarray(poses, np.float64)
    return compose(p, sample_increments(delta, len(p), noise, rng))


def scaled_noise(noise: OdometryNoise, factor: float) -> OdometryNoise:
    """The same model with every standard deviation multiplied by ``factor``."""
    return OdometryNoise(
        noise.sigma_scale * factor,
        noise.sigma_xy_m * factor,
        noise.sigma_yaw_deg * factor,
        noise.sigma_yaw_per_m_deg * factor,
        noise.sigma_turn_scale * factor,
    )


@dataclass(frozen=True)
class SensorNoise:
    """The sensor noise one run assumes, given once to every estimator of the run (the
    particle or grid filter and the GTSAM smoother): the odometry increments' noise, its
    inflation on a frame whose odometry reports no motion at all, and the GPS std of
    fixes without a usable covariance."""

    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    no_odometry_inflation: float = 3.0  # noise multiplier of a link with no motion at all
    gps_sigma_m: float = 10.0  # fixes without a usable covariance

    def __post_init__(self) -> None:
        check(self, positive=("gps_sigma_m",), at_least={"no_odometry_inflation": 1.0})


# ---------------------------------------------------------------- without odometry


@dataclass(frozen=True)
class VelocityNoise:
    """Constant-velocity motion for frames without odometry (Mapillary, dashcams).

    Each hypothesis carries a speed ``v`` (m/s, forward along its heading, >= 0) and a
    turn rate ``w`` (deg/s, clockwise). Over ``dt`` seconds:

        forward = v dt + n_f,  left = n_l,  dyaw = w dt + n_y
        v' = |v exp(n_r) + n_a|  (at most max_speed),
             n_r ~ N(0, sigma_speed_rel^2 dt),  n_a ~ N(0, sigma_speed_abs^2 dt)
        w' = w exp(-dt / tau) + n_w,          n_w ~ N(0, sigma_turn^2 (1 - exp(-2 dt / tau)))

    a speed that changes by a few percent per second (a random walk in log-speed, plus a
    small absolute part so a stopped camera can start) and a mean-reverting
    (Ornstein-Uhlenbeck) turn rate; it covers pedestrians and urban cars, at a few frames
    per second or one frame every few seconds (Mapillary). ``n_f``, ``n_l``, ``n_y`` keep the
    sampled paths from collapsing. Measured on a 16-frame held-out walk (1 m/s, one frame
    per 3.8 s): an absolute random walk of 1.5 m/s^2 dt lost the speed every frame (a
    quarter of the particles piled at 0 m/s, the track fell 10-15 m behind).

    Turning around: walkers turn back and cars make U-turns, 180 deg within one frame
    interval, which the turn rate reaches only in its tail. With probability
    ``1 - exp(-turn_around_rate_hz dt)`` per step a hypothesis turns around instead:
    heading + 180 deg (+ ``n_y``), forward ``u v dt`` with ``u ~ U(-1, 1)`` (it went on
    for a part of the interval and came back for the rest), turn rate reset to its
    stationary noise. Without it the panoramic filter of bench_faults' Helsinki walk
    without odometry lost the two frames after its U-turn (12 m off): the turn gate keeps
    injected samples from turning a track, so only the motion model can (bench/README.md,
    "Without odometry a hypothesis may turn around"). None turns around on a step whose
    turn is measured (visual odometry without a scale: ``turn_around=False``)."""

    sigma_speed_rel: float = 0.1  # log-speed random walk, per sqrt(s)
    sigma_speed_abs_mps: float = 0.2  # absolute speed random walk, m/s per sqrt(s)
    max_speed_mps: float = 30.0
    init_max_speed_mps: float = 15.0  # initial speeds ~ U(0, this) without a hint
    sigma_turn_dps: float = 20.0  # stationary std of the turn rate
    turn_tau_s: float = 2.0  # its correlation time
    sigma_forward_m: float = 0.3  # per step, plus sigma_forward_rel * |v dt|
    sigma_forward_rel: float = 0.1
    sigma_left_m: float = 0.3
    sigma_yaw_deg: float = 2.0
    turn_around_rate_hz: float = 0.005  # turns back per second (0: never)

    def __post_init__(self) -> None:
        check(
            self,
            positive=("max_speed_mps", "init_max_speed_mps", "turn_tau_s"),
            non_negative=("sigma_speed_rel", "sigma_speed_abs_mps", "sigma_turn_dps",
                          "sigma_forward_m", "sigma_forward_rel", "sigma_left_m",
                          "sigma_yaw_deg", "turn_around_rate_hz"),
        )  # fmt: skip


def propagate_velocity(
    poses: ArrayLike,
    velocity: ArrayLike,
    dt_s: float,
    noise: VelocityNoise,
    rng: np.random.Generator,
    turn_around: bool = True,
) -> tuple[F64, F64]:
    """Poses ``[N x 3]`` and velocities ``[N x 2] (speed_mps, turn_dps)`` after ``dt_s``
    (``VelocityNoise``); returns new arrays. ``turn_around=False``: no hypothesis turns
    around (the step's turn is measured: visual odometry without a scale)."""
    p = np.asarray(poses, np.float64)
    vel = np.asarray(velocity, np.float64)
    n = len(p)
    dt = max(float(dt_s), 0.0)
    z = rng.standard_normal((5, n))
    step = vel[:, 0] * dt
    inc = np.empty((n, 3))
    inc[:, 0] = step + (noise.sigma_forward_m + noise.sigma_forward_rel * step) * z[0]
    inc[:, 1] = noise.sigma_left_m * z[1]
    inc[:, 2] = vel[:, 1] * dt + noise.sigma_yaw_deg * z[2]
    out_v = np.empty_like(vel)
    sq = np.sqrt(dt)
    z6 = rng.standard_normal(n)
    speed = (
        vel[:, 0] * np.exp(noise.sigma_speed_rel * sq * z[3]) + noise.sigma_speed_abs_mps * sq * z6
    )
    out_v[:, 0] = np.minimum(np.abs(speed), noise.max_speed_mps)
    a = np.exp(-dt / noise.turn_tau_s)
    turn_noise = noise.sigma_turn_dps * np.sqrt(1.0 - a * a) * z[4]
    out_v[:, 1] = vel[:, 1] * a + turn_noise
    if turn_around and noise.turn_around_rate_hz > 0 and n:
        back = rng.random(n) < -np.expm1(-noise.turn_around_rate_hz * dt)
        if back.any():
            inc[back, 0] = rng.uniform(-1.0, 1.0, int(back.sum())) * step[back]
            inc[back, 2] = 180.0 + noise.sigma_yaw_deg * z[2, back]
            out_v[back, 1] = turn_noise[back]
    return compose(p, inc), out_v


def initial_velocities(
    n: int,
    noise: VelocityNoise,
    rng: np.random.Generator,
    speed_hint_mps: float | None = None,
) -> F64:
    """``[n x 2]`` initial (speed, turn rate): speeds uniform up to ``init_max_speed_mps``,
    half of them around ``speed_hint_mps`` (e.g. from GPS displacement) when given."""
    v = rng.uniform(0.0, noise.init_max_speed_mps, n)
    if speed_hint_mps is not None and np.isfinite(speed_hint_mps):
        m = n // 2
        sd = max(1.0, 0.3 * float(speed_hint_mps))
        v[:m] = np.abs(rng.normal(float(speed_hint_mps), sd, m))
    w = rng.normal(0.0, noise.sigma_turn_dps * 0.25, n)
    return np.column_stack([np.minimum(v, noise.max_speed_mps), w])


def yaw_bin(yaw_deg: ArrayLike, k: int) -> NDArray[np.int64]:
    """The nearest of ``k`` equal yaw bins (bin i centred on i * 360 / k deg) of each
    heading ``yaw_deg``."""
    return np.rint(np.asarray(yaw_deg, np.float64) * k / 360.0).astype(np.int64) % k


def heading_log_prior(yaw_deg: ArrayLike, prior: ArrayLike) -> F64:
    """Log of ``prior`` ``[K]`` (the probability of K equal yaw bins, bin i centred on
    i * 360 / K deg, normalized here) at the bin of each heading ``yaw_deg``; a bin of
    zero probability gives a finite, very low value (1e-12)."""
    p = np.asarray(prior, np.float64).ravel()
    if p.size == 0 or not np.all(np.isfinite(p)) or p.min() < 0 or p.sum() <= 0:
        raise ValueError("heading prior must be non-negative, finite and not all zero")
    p = p / p.sum()
    return np.asarray(np.log(p[yaw_bin(yaw_deg, p.size)] + 1e-12), np.float64)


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
