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

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.geo import compose

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class OdometryNoise:
    """How odometry errs, per increment (see the module docstring)."""

    sigma_scale: float = 0.05  # relative std of the travelled distance (shared fwd/left)
    sigma_xy_m: float = 0.05  # additive std on forward and left, metres
    sigma_yaw_deg: float = 0.5  # additive heading std per increment, degrees
    sigma_yaw_per_m_deg: float = 0.3  # heading std growing with distance, degrees per metre
    sigma_turn_scale: float = 0.05  # relative std of the turn angle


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
