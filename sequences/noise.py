"""Simulated sensor noise, one model for every simulated sequence: the synthetic
sequences (GPS and odometry) and the odometry the Mapillary importer simulates from
computed poses. Recorded in log metadata.

GPS (per axis, east and north independently):
    fix_k = truth_k + b_k + w_k (+ an outlier offset with probability ``outlier_prob``)
    b_k = phi_k b_{k-1} + sqrt(1 - phi_k^2) sigma_b n_k,  phi_k = exp(-dt_k / tau)
a first-order Gauss-Markov bias, stationary (b_0 ~ N(0, sigma_b^2)); w_k ~ N(0, sigma_w^2)
white noise; outliers add a jump of 30-80 m in a uniform direction. The fix's reported
ENU covariance is the model's honest total: (sigma_b^2 + sigma_w^2) on the horizontal
diagonal (outliers are not announced, as with a real receiver).

Odometry (VO-like): the true relative motion between consecutive frames
``geo.between(gt_{k-1}, gt_k) = (forward, left, dyaw)`` becomes
    forward (1 + s) + n_f,  left + n_l,  dyaw + n_h,
    n_f, n_l ~ N(0, (translation_sigma |step| + translation_sigma_m)^2),
    n_h ~ N(0, (sigma_h + heading_sigma_per_deg |dyaw|)^2),
with one scale error ``s`` per sequence (|s| in 1-3 %, random sign) and one per-frame
heading std sigma_h per sequence (0.2-1 deg/frame); the increments are integrated from the
identity pose of the ``odom`` frame, so the odometry drifts as real VO does. The
importer's presets (``ODOM_PRESETS``: none, low, high) have no scale error and a fixed
sigma_h.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.geo import between, compose

F64 = NDArray[np.float64]


def _check_range(conf: object, name: str, below: float = math.inf) -> None:
    """A ``(lo, hi)`` field that ``rng.uniform`` draws from: ``0 <= lo <= hi < below``."""
    v = getattr(conf, name)
    if len(v) != 2 or not (0.0 <= v[0] <= v[1] < below and math.isfinite(v[1])):
        bound = f" < {below:g}" if math.isfinite(below) else ""
        raise ConfigError(
            f"{type(conf).__name__}.{name} must be a range 0 <= lo <= hi{bound}, got {v!r}"
        )


@dataclass(frozen=True)
class GpsNoise:
    """Ranges ``(lo, hi)`` are drawn once per sequence (``gps_errors``); ``(v, v)`` is a fixed
    value."""

    bias_sigma_m: tuple[float, float] = (5.0, 10.0)
    bias_tau_s: float = 30.0
    white_sigma_m: tuple[float, float] = (2.0, 3.0)
    outlier_prob: float = 0.01
    outlier_m: tuple[float, float] = (30.0, 80.0)
    vertical_sigma_m: float = 5.0  # reported only (the fix's altitude is the truth)

    def __post_init__(self) -> None:
        for name in ("bias_sigma_m", "white_sigma_m", "outlier_m"):
            _check_range(self, name)
        check(
            self,
            positive=("bias_tau_s",),
            non_negative=("vertical_sigma_m",),
            fraction=("outlier_prob",),
        )


@dataclass(frozen=True)
class OdomNoiseModel:
    scale_error: tuple[float, float] = (0.01, 0.03)  # |s|, random sign per sequence
    heading_sigma_deg: tuple[float, float] = (0.2, 1.0)  # per frame
    translation_sigma: float = 0.01  # relative to the step length, forward and left
    translation_sigma_m: float = 0.0  # absolute, per step, forward and left
    heading_sigma_per_deg: float = 0.0  # relative to the step's turn

    def __post_init__(self) -> None:
        _check_range(self, "scale_error", below=1.0)  # 1 + s keeps the step's direction
        _check_range(self, "heading_sigma_deg")
        check(
            self, non_negative=("translation_sigma", "translation_sigma_m", "heading_sigma_per_deg")
        )

    @property
    def is_zero(self) -> bool:
        return not any(
            (*self.scale_error, *self.heading_sigma_deg, self.translation_sigma,
             self.translation_sigma_m, self.heading_sigma_per_deg)
        )  # fmt: skip


ODOM_PRESETS: dict[str, OdomNoiseModel] = {
    "none": OdomNoiseModel((0.0, 0.0), (0.0, 0.0), 0.0),
    "low": OdomNoiseModel((0.0, 0.0), (0.2, 0.2), 0.01, 0.02, 0.01),
    "high": OdomNoiseModel((0.0, 0.0), (1.0, 1.0), 0.05, 0.1, 0.05),
}


@dataclass(frozen=True)
class GpsDraw:
    """The per-sequence parameters drawn from ``GpsNoise`` and the per-frame errors."""

    bias_sigma_m: float
    white_sigma_m: float
    tau_s: float
    errors: F64  # [N x 2] total error, ENU m
    bias: F64  # [N x 2]
    outlier: NDArray[np.bool_]  # [N]
    covariance_enu: F64  # [3 x 3], the same for every fix


def gps_errors(
    timestamps_ns: NDArray[np.int64], model: GpsNoise, rng: np.random.Generator
) -> GpsDraw:
    """Seeded GPS errors ``[N x 2]`` for frames at ``timestamps_ns``."""
    n = len(timestamps_ns)
    sb = float(rng.uniform(*model.bias_sigma_m))
    sw = float(rng.uniform(*model.white_sigma_m))
    t = np.asarray(timestamps_ns, np.int64)
    dt = np.diff(t).astype(np.float64) * 1e-9
    phi = np.exp(-dt / model.bias_tau_s)
    bias = np.empty((n, 2))
    if n:
        bias[0] = rng.normal(0.0, sb, 2)
    kick = rng.normal(0.0, 1.0, (max(n - 1, 0), 2))
    for k in range(1, n):
        bias[k] = phi[k - 1] * bias[k - 1] + np.sqrt(1.0 - phi[k - 1] ** 2) * sb * kick[k - 1]
    white = rng.normal(0.0, sw, (n, 2))
    out = rng.random(n) < model.outlier_prob
    ang = rng.uniform(0.0, 2 * np.pi, n)
    mag = rng.uniform(*model.outlier_m, n)
    jump = np.stack([np.cos(ang), np.sin(ang)], -1) * mag[:, None] * out[:, None]
    var = sb**2 + sw**2
    cov = np.diag([var, var, model.vertical_sigma_m**2])
    return GpsDraw(sb, sw, model.bias_tau_s, bias + white + jump, bias, out, cov)


@dataclass(frozen=True)
class OdomDraw:
    scale_error: float
    heading_sigma_deg: float
    poses: F64  # [N x 3] integrated odometry in the "odom" frame (starts at identity)
    increments: F64  # [N-1 x 3] noisy (forward_m, left_m, dyaw_deg)


def draw_odometry_errors(model: OdomNoiseModel, rng: np.random.Generator) -> tuple[float, float]:
    """The per-sequence draws: scale error ``s`` (random sign) and heading std sigma_h."""
    s = float(rng.uniform(*model.scale_error)) * (1.0 if rng.random() < 0.5 else -1.0)
    return s, float(rng.uniform(*model.heading_sigma_deg))


def perturb_increments(
    true: F64, s: float, sh: float, model: OdomNoiseModel, rng: np.random.Generator
) -> F64:
    """Noisy increments ``[K x 3]`` for the true ones (module docstring)."""
    true = np.asarray(true, np.float64).reshape(-1, 3)
    k = len(true)
    step = np.hypot(true[:, 0], true[:, 1])
    inc = true.copy()
    z = rng.normal(0.0, 1.0, k)
    inc[:, 0] = (
        true[:, 0] * (1.0 + s) + z * model.translation_sigma * step + z * model.translation_sigma_m
    )
    z = rng.normal(0.0, 1.0, k)
    inc[:, 1] = true[:, 1] + z * model.translation_sigma * step + z * model.translation_sigma_m
    z = rng.normal(0.0, 1.0, k)
    inc[:, 2] = true[:, 2] + z * (sh + model.heading_sigma_per_deg * np.abs(true[:, 2]))
    return inc


def odometry(gt: F64, model: OdomNoiseModel, rng: np.random.Generator) -> OdomDraw:
    """Seeded drifting odometry for ground-truth poses ``[N x 3]``."""
    gt = np.asarray(gt, np.float64).reshape(-1, 3)
    n = len(gt)
    s, sh = draw_odometry_errors(model, rng)
    inc = perturb_increments(between(gt[:-1], gt[1:]), s, sh, model, rng)
    poses = np.zeros((n, 3))
    for k in range(1, n):
        poses[k] = compose(poses[k - 1], inc[k - 1])
    return OdomDraw(s, sh, poses, inc)


def noise_metadata(gps_model: GpsNoise, odom_model: OdomNoiseModel, g: GpsDraw, o: OdomDraw) -> str:
    """The noise models and this sequence's draws, JSON for the log's metadata."""
    return json.dumps(
        {
            "gps": {
                "model": "gauss-markov bias + white + outliers",
                "config": asdict(gps_model),
                "bias_sigma_m": g.bias_sigma_m,
                "white_sigma_m": g.white_sigma_m,
                "bias_tau_s": g.tau_s,
                "outliers": int(g.outlier.sum()),
            },
            "odom": {
                "model": "vo increments: scale error, heading noise, integrated (drifts)",
                "config": asdict(odom_model),
                "scale_error": o.scale_error,
                "heading_sigma_deg": o.heading_sigma_deg,
                "start": "identity pose of the odom frame at frame 0",
            },
        },
        sort_keys=True,
    )
