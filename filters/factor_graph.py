"""GTSAM smoother over a sequence: odometry BetweenFactors + robust volume-mode priors.

Pose ``i`` is the variable ``X(i)`` (gtsam.symbol_shorthand). Built-in factors but for the
odometry's scale and the opt-in GPS bias model:

- ``BetweenFactorPose2(X(i), X(i+1))`` from the odometry increment, covariance from
  ``filters.motion.increment_covariance`` (the particle filter's noise model); with the
  odometry's scale factor as a state S(0) (the default, below) the same error with the
  increment's translation times S(0), a ``gtsam.CustomFactor``;
- one measurement per frame from its volume's modes (``VolumeLikelihood.modes``):
  a ``PriorFactorPose2`` at the mode, its covariance rotated into the factor's frame,
  under a robust kernel (``gtsam.noiseModel.Robust``, Huber or Cauchy);
- optional robust GPS ``PoseTranslationPrior2D`` factors (world-frame translation);
- a very weak anchor prior on frame 0 at its initial guess, so a graph without any
  absolute measurement stays solvable (it moves nothing measurable).

Conventions: our yaw is compass (clockwise from north, degrees); GTSAM's Pose2 theta is
counter-clockwise from east in radians (``geo.to_gtsam_xyt``). GTSAM's Pose2 tangent is
(x, y, theta) in the *body* frame, so a world covariance ``S`` over (x_m, y_m, yaw_deg)
becomes ``J S J^T`` with ``J = blockdiag(R(theta)^T, -pi/180)``.

Measurement factor choice (``measurement``): "mode" puts one robust prior at the volume's
best mode; "max_mixture" keeps the top-K modes and, Olson & Agarwal's max-mixture, uses for
each frame the component (mode) with the highest weighted Gaussian likelihood at the
current estimate, re-selecting and re-optimizing until the selection is stable (each
inner solve is built-in factors, so it stays fast). Measured with
``python -m bench.bench_filters`` (1,000 frames of synthetic multi-modal volumes, the top
mode > 3 m off in 22 % of frames, particle-filter initialization at ATE 0.56 m): ATE
mode + Huber 0.28 m, mode + Cauchy 0.32 m, max-mixture + Huber 0.24 m, max-mixture +
Cauchy 0.29 m; on 2-mode lists with the top mode wrong in 25 % of frames, mode 0.18 m vs
max-mixture 0.12 m. Max-mixture costs 2-4 LM solves instead of one (0.3-0.4 s vs 0.1 s
per 1,000 frames). Default: max-mixture; "mode" is the cheaper fallback. (gtsam's hybrid
factors would make the selection discrete inference; the alternation above keeps to
built-in Gaussian factors.)

Kernel and first selection (``robust``, ``robust_k``, ``mixture_start``). The synthetic
volumes above have a right mode in every frame; a real one, above all a pinhole's, often
has none near the camera, and Huber's pull on a mode 5 sd away never fades. Default:
Cauchy with k = 1 (a mode 1 sd off weighs half, 3 sd a tenth). The max-mixture is a
non-convex problem solved locally: started from every frame's top mode ("top") its
first solve can land on a consistent run of wrong modes and stay there; started from the
modes most likely at the filter's estimates it stays where the filter was, wrong or right.
``mixture_start="both"`` (default) solves from each and keeps the one of lower
``mixture_cost`` (the negative log-likelihood of the mixture: the graph's error plus each
selected mode's ``-log w + log det / 2``); one LM round trip more, 0.7 s per 1,000 frames.
Measured on 82 recorded runs (bench_faults' 120-frame sequences in Helsinki and
bavaria_small, both cameras, the feature-poor walk, sequences 100, 103 and 104; the
smoother re-run on each run's records with ``python -m bench.bench_smoother``;
bench/README.md, "The smoother lets go of wrong modes"), Huber 1.345 with the top start
-> the defaults: the smoothed track more than a point below its filter in 5 of the 82
runs -> 1 (bavaria_small's dashcam without odometry 57.5 against 80.8 -> 95.8; left: the
Helsinki dashcam's kidnapping, 86.7 against 88.3); on the 46 dashcam runs smoothed PR@5m
94.6 -> 97.0, PR@1m 55.7 -> 63.6, errors inside the 95 % ellipse 85.1 -> 95.0 %; on the
36 panoramic ones 98.0 -> 98.1, 92.8 -> 92.3 (PR@1m 5-9 points lower without odometry on
four of five), 95.5 -> 97.4 %.
Huber with either start, Cauchy with k = 0.5, 0.7, 1.345 or 2 each leave more runs below
their filter or a lower dashcam PR@5m. The cost: where the top mode is right the kernel
averages less; on the synthetic sequences of ``bench_filters --quick`` ATE 0.12 -> 0.16 m
(1,000 frames) and 0.37 -> 0.49 m (300 frames without odometry).

Outliers, ``optimizer``: "lm" keeps the kernels above; "gnc" runs GTSAM 4.3's
``GncLMOptimizer`` with the truncated-least-squares loss on plain Gaussian measurement
factors, the anchor and the motion links as known inliers. On synthetic graphs with a
40-frame 100 m GPS jump (``python -m bench.bench_filters --quick``) GNC lets go of the
jumped fixes: max error in the jump 0.60 m vs 0.79 m Huber, 0.87 m Cauchy, at 2x the
time. On the shipped model's volumes (120-frame held-out sequences of Helsinki and
bavaria_small, smoothing the same filter records, PR@1m) they are even: Helsinki 33.3 LM
vs 38.3 GNC, bavaria 70.8 vs 69.2, and LM is ahead on the 16-frame test sequence; in
``localize`` the GPS gate (``rho_track.pipeline.sequential``) keeps faulty fixes out
before the smoother sees them, so LM with a kernel, one solve cheaper, stays the default. On
those sequences the smoother without GPS factors was better than with them at inflation 2
(PR@1m 81.7 vs 70.8, 36.7 vs 33.3): the synthetic GPS bias is correlated over ~30 s
(8 frames), so treating each fix as independent counts it 8 times; ``gps_inflation`` 5
(about 2 x sqrt(8)) keeps GPS as a weak anchor.

GPS errors, ``gps_model="bias"`` (opt-in, with the LM optimizer): instead of inflating
independent fixes, each fix gets a bias state B(j) (ENU m), ``t(X(i)) + B(j) = fix``
under the white share ``gps_white_share`` of the fix's stated variance, and the biases
are a first-order Gauss-Markov process (``gps_bias_tau_s``; the rest of the variance is
its stationary variance): the model ``sequences.noise.GpsNoise`` renders, so the
smoother takes the fixes' displacements at their white noise and their absolute place at
the bias's. With headings held it gives the closed-form Gaussian posterior (tests).
Measured on the shipped model's dashcam benchmark (``bench_faults --camera pinhole --set
tracking.smoother.gps_model=bias``, both regions, the same filter records, at 46e371d,
before 8844302 changed the filter's draws): without odometry in Helsinki smoothed PR@5m
45.0 -> 48.3 (its filter 48.3) but in bavaria_small 74.2 -> 62.5, and smoothed PR@1m
lower in 15 of the 18 cases (bavaria_small clean 72.5 -> 59.2); it costs 2-4 s per 120
frames without odometry against 0.1-0.3 s (Python factors). Re-smoothing the filter
records of six no-odometry sequences (panoramas and the dashcam, two models) it lifted
the dashcam's smoothed track to its filter's in three and left the panoramas as they
were. Not the default: with these two parameters it loses more than it gains; it is for
GPS whose bias and white noise are known.

Links without odometry: the filter's velocity increment over the frame interval
(``motions``) under the loose ``velocity`` noise: its distance within 30 %, its turn
hardly at all (90 deg, plus 100 % of the turn). The links are then forward-only moves,
so the heading follows the direction of travel between the volumes' modes, not the
filter's turn rate, which is noise where the filter hops between a weak volume's modes.
Measured on 300 synthetic frames without odometry (``bench_filters``, sharp volumes, a
filter that stays right): ATE 0.38 m (0.29 with the earlier 3 deg and half the turn:
where the filter is right, its turn rate helps a little), against 20.1 m with zero
increments (which tie every frame to its predecessor's position). On bench_faults'
no-odometry sequences (120 frames, shipped checkpoint, the smoother re-run on the same
filter records, 2026-12-24), smoothed PR@5m before -> now: five dashcam walks and
drives 42.5 -> 55.0, 21.7 -> 68.3, 23.3 -> 42.5 (feature-poor), 33.3 -> 62.5, 36.7 ->
69.2 (filtered 52.5, 47.5, 40.8, 53.3, 65.0), the tests' 24-frame dashcam 12.5 -> 45.8
(filtered 54.2); five panoramic ones 92.5 -> 92.5 (OR@5deg 92.5 -> 99.2), 90.8 -> 98.3,
96.7 -> 100, 91.7 -> 100, 95.0 -> 100 (bench/README.md, Faults).
``gtsam.ConstantVelocityFactor`` needs NavState (3D pose and velocity, an IMU-style state) for what
a planar BetweenFactorPose2 built from the filter's speed and turn rate already carries.

Odometry scale (``odometry_scale``): VO and wheel odometry err by a scale factor that
lasts the sequence (``sequences.noise``: 1-3 %); the filter's particles carry one, and its
final estimate was the smoother's fixed factor. The filter's estimate wanders (a random
walk per increment and resampling; on the feature-poor dashcam walk 0.966-0.970 at
frames 25-55, 0.954 at the end, where the log's odometry reads 2.7 % long), and re-smoothing
that run's records with the factor held at 0.954 / 0.963 / 0.973 / 0.982 gives smoothed
PR@1m 44.2 / 57.5 / 70.0 / 74.2: along a road with few features the modes hold the track
loosely (their std 2-4 m) and the odometry's error builds up. "estimate" makes the factor
a state S(0), started at the filter's estimate, under the prior the filter's particles
start from, N(1, ``odometry_scale_sigma`` = 0.05); "filter" holds it (and so does GNC,
which cannot copy the Python factor). Measured by re-smoothing the 82 recorded runs of
bench_faults (``python -m bench.bench_smoother``, bench/README.md, "The smoother's own
odometry scale"), "filter" -> "estimate": dashcam (46 runs) smoothed PR@5m 98.0 -> 98.2,
PR@1m 64.4 -> 65.2, inside the 95 % ellipse 95.3 -> 96.6 %; panoramas (36) 99.2 -> 99.2,
93.4 -> 93.5, 98.5 -> 98.7 %; smoothed more than a point below its filter in 2 runs -> 1
(the Helsinki dashcam's kidnapping, 87.5 -> 99.2; left: the dashcam on Helsinki walk 104
without odometry, which has no odometry to scale). The modes carry little of the scale: the
estimate moves from the filter's by 0-2 % (feature-poor walk 0.954 -> 0.959, PR@1m 44.2
-> 48.3), and PR@1m falls where it moves the wrong way (the dashcam on Helsinki walk
103, clean, 70.8 -> 60.8). A prior of 0.02 would give 69.2 on the dashcam's 46, but only because the
benchmark's errors are 1-3 %: with a 10 % error (``odom_scale``) bavaria_small's PR@1m
falls 95.0 -> 71.7. It costs 0.17 s more per 120 frames (0.28 s against 0.11 s).

Covariance: GTSAM's marginals at the solution, times ``covariance_scale`` (a calibration
factor; scaling every noise model alike would scale the marginals and keep the solution,
so the factor moves no pose). Measured with ``python -m bench.bench_consistency --scales
1,0.7,0.5,0.4,0.33`` (the demo's sequence and three 100-frame logs of three maps, shipped
checkpoint, 2026-12-22, bench/results/smoothed_covariance_scale.json): at 1, 92.7 / 97 /
100 / 97 % of the smoothed errors inside their 95 % ellipse, mean NEES 1.8 / 1.7 / 1.4 /
2.5; at 0.7 84.7-100 %, at 0.5 64-100 %: a smaller factor makes the tails over-confident
although bench_faults' Helsinki walk (100 % inside, mean NEES 0.65-0.9 in seven of its
ten cases) would allow it. Default 1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, S, X
from numpy.typing import ArrayLike, NDArray

from filters.likelihood import VolumeMode
from filters.motion import OdometryNoise, SensorNoise, increment_covariance, scaled_noise
from rho_track.config import check, override
from rho_track.errors import ConfigError
from rho_track.geo import from_gtsam_xyt, to_gtsam_xyt, yaw_difference

F64 = NDArray[np.float64]
GpsFix2 = tuple[ArrayLike, ArrayLike]  # (xy [2] ENU metres, covariance [2 x 2] or [3 x 3])

_DEG = np.pi / 180.0
_MEASUREMENTS = ("mode", "max_mixture")
_KERNELS = ("huber", "cauchy", "none")
_OPTIMIZERS = ("gnc", "lm")
_MIXTURE_STARTS = ("both", "initial", "top")
_GPS_MODELS = ("bias", "inflated")
_SCALES = ("estimate", "filter")


@dataclass(frozen=True)
class SmootherConfig:
    measurement: str = "max_mixture"  # "mode" | "max_mixture" (module docstring)
    robust: str = "cauchy"  # measurement kernel: "cauchy" | "huber" | "none" (docstring)
    robust_k: float = 1.0  # kernel threshold, in standard deviations
    max_mixture_iterations: int = 6  # re-selections at most
    # the first selection: "initial" (each frame's mode most likely at the initial guess,
    # the filter's estimate) | "top" (every frame's best mode) | "both" (solve from each,
    # keep the lower mixture_cost; with optimizer "gnc" that cost is the plain graph's,
    # not GNC's truncated one); module docstring
    mixture_start: str = "both"
    min_sigma_m: float = 0.25  # floor on a mode's position std
    min_sigma_deg: float = 1.0  # floor on a mode's yaw std
    # GPS: "inflated" (each fix independent, its std times gps_inflation) | "bias" (a
    # Gauss-Markov bias state per fix; module docstring, GPS errors)
    gps_model: str = "inflated"
    gps_inflation: float = 5.0  # "inflated": GPS std multiplier (correlated bias)
    gps_bias_tau_s: float = 30.0  # "bias": its correlation time
    gps_white_share: float = 0.2  # "bias": the share of a fix's variance that is white
    gps_robust_k: float = 1.345  # Huber threshold of the GPS factors
    optimizer: str = "lm"  # "lm" (robust kernels) | "gnc" (GncLMOptimizer, TLS); docstring
    gnc_inlier_probability: float = 0.997  # TLS: beyond this chi-square quantile, dropped
    # links without odometry: the filter's velocity increment, loosely, and its turn
    # hardly at all (module docstring, Links without odometry)
    velocity: OdometryNoise = field(
        default_factory=lambda: OdometryNoise(
            sigma_scale=0.3, sigma_xy_m=0.5, sigma_yaw_deg=90.0, sigma_yaw_per_m_deg=1.0,
            sigma_turn_scale=1.0,
        )
    )  # fmt: skip
    anchor_sigma: float = 1e4  # the weak frame-0 anchor (m and rad)
    # the odometry's scale factor: "estimate" (one state S(0) of the graph, started at the
    # filter's estimate, under the prior N(1, odometry_scale_sigma^2) the filter's particles
    # start from) | "filter" (held at the filter's estimate); module docstring, Odometry scale
    odometry_scale: str = "estimate"
    odometry_scale_sigma: float = 0.05
    # the marginal covariances times this factor (module docstring, Covariance); the
    # estimate does not depend on it
    covariance_scale: float = 1.0
    max_iterations: int = 100  # Levenberg-Marquardt
    relative_error_tol: float = 1e-8

    def __post_init__(self) -> None:
        check(
            self,
            one_of={"measurement": _MEASUREMENTS, "robust": _KERNELS, "optimizer": _OPTIMIZERS,
                    "gps_model": _GPS_MODELS, "mixture_start": _MIXTURE_STARTS,
                    "odometry_scale": _SCALES},
            positive=("robust_k", "min_sigma_m", "min_sigma_deg", "gps_robust_k",
                      "anchor_sigma", "max_iterations", "covariance_scale", "gps_bias_tau_s",
                      "odometry_scale_sigma"),
            non_negative=("max_mixture_iterations", "relative_error_tol"),
            at_least={"gps_inflation": 1.0},
        )  # fmt: skip
        if self.gps_model == "bias" and self.optimizer == "gnc":  # GNC clones its factors,
            raise ConfigError(  # which gtsam cannot do for the bias model's Python factors
                "SmootherConfig.gps_model 'bias' needs optimizer 'lm' (GNC cannot copy its "
                "custom factors)"
            )
        if not 0.0 < self.gps_white_share < 1.0:
            raise ConfigError(
                f"SmootherConfig.gps_white_share must be in (0, 1), got {self.gps_white_share!r}"
            )
        if not 0.0 < self.gnc_inlier_probability < 1.0:
            raise ConfigError(
                f"SmootherConfig.gnc_inlier_probability must be in (0, 1), got "
                f"{self.gnc_inlier_probability!r}"
            )


def smoother_config(**overrides: object) -> SmootherConfig:
    """The default config with ``key=value`` overrides; unknown keys raise ConfigError."""
    return override(SmootherConfig(), **overrides)


# ---------------------------------------------------------------- conversions


def pose_to_gtsam(pose: ArrayLike) -> gtsam.Pose2:
    return gtsam.Pose2(*to_gtsam_xyt(np.asarray(pose, np.float64)))


def world_cov_to_local(pose: ArrayLike, cov: ArrayLike) -> F64:
    """Covariance over world (x_m, y_m, yaw_deg) at ``pose`` -> GTSAM Pose2 tangent
    (x, y, theta) in the pose's body frame."""
    theta = float(to_gtsam_xyt(np.asarray(pose, np.float64))[2])
    c, s = np.cos(theta), np.sin(theta)
    j = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, -_DEG]])
    return np.asarray(j @ np.asarray(cov, np.float64) @ j.T)


def local_cov_to_world(pose: ArrayLike, cov: ArrayLike) -> F64:
    """Inverse of ``world_cov_to_local``."""
    theta = float(to_gtsam_xyt(np.asarray(pose, np.float64))[2])
    c, s = np.cos(theta), np.sin(theta)
    j = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, -1.0 / _DEG]])
    return np.asarray(j @ np.asarray(cov, np.float64) @ j.T)


def increment_to_gtsam(delta: ArrayLike) -> gtsam.Pose2:
    """``(forward_m, left_m, dyaw_deg)`` -> the relative Pose2 (dyaw is clockwise)."""
    f, lft, dyaw = (float(v) for v in np.asarray(delta, np.float64))
    return gtsam.Pose2(f, lft, -dyaw * _DEG)


def _kernel(name: str, k: float) -> gtsam.noiseModel.mEstimator.Base | None:
    if name == "huber":
        return gtsam.noiseModel.mEstimator.Huber.Create(k)
    if name == "cauchy":
        return gtsam.noiseModel.mEstimator.Cauchy.Create(k)
    return None


def _noise(cov: F64, kernel: gtsam.noiseModel.mEstimator.Base | None) -> gtsam.noiseModel.Base:
    gauss = gtsam.noiseModel.Gaussian.Covariance(np.ascontiguousarray(cov))
    return gauss if kernel is None else gtsam.noiseModel.Robust.Create(kernel, gauss)


def _floored(cov: F64, config: SmootherConfig) -> F64:
    ev, vec = np.linalg.eigh(0.5 * (cov[:2, :2] + cov[:2, :2].T))
    out = np.array(cov, np.float64)
    out[:2, :2] = (vec * np.maximum(ev, config.min_sigma_m**2)) @ vec.T
    out[2, 2] = max(out[2, 2], config.min_sigma_deg**2)
    return out


# ---------------------------------------------------------------- graph pieces


def odometry_factor(i: int, delta: ArrayLike, noise: OdometryNoise) -> gtsam.BetweenFactorPose2:
    """The BetweenFactor X(i) -> X(i+1) of one increment."""
    j = np.diag([1.0, 1.0, -_DEG])
    cov = j @ increment_covariance(delta, noise) @ j.T
    return gtsam.BetweenFactorPose2(X(i), X(i + 1), increment_to_gtsam(delta), _noise(cov, None))


def _scaled_between_error(delta: F64) -> _ErrorFn:
    """The error of an odometry increment ``delta`` whose length is off by the scale state
    S(0): BetweenFactorPose2's ``Logmap(z(s)^-1 X(i)^-1 X(i+1))`` with ``z(s)`` the
    increment's translation times ``s`` (Jacobians by the chain rule through gtsam's own
    ``between`` and ``Logmap`` derivatives)."""
    f, lft, dyaw = (float(v) for v in delta)
    rot = -dyaw * _DEG

    def error(this: gtsam.CustomFactor, v: gtsam.Values, h: Any) -> F64:
        keys = this.keys()
        p0, p1, s = v.atPose2(keys[0]), v.atPose2(keys[1]), float(v.atVector(keys[2])[0])
        z = gtsam.Pose2(s * f, s * lft, rot)
        hb0, hb1 = np.zeros((3, 3), order="F"), np.zeros((3, 3), order="F")
        hz, hc, hl = (np.zeros((3, 3), order="F") for _ in range(3))
        b = p0.between(p1, hb0, hb1)
        c = z.between(b, hz, hc)
        e = np.asarray(gtsam.Pose2.Logmap(c, hl), np.float64)
        if h is not None:
            lc = hl @ hc
            h[0] = lc @ hb0
            h[1] = lc @ hb1
            # d z / d s in z's tangent: the increment's translation rotated into z's frame
            cz, sz = np.cos(rot), np.sin(rot)
            dz = np.array([[cz * f + sz * lft], [-sz * f + cz * lft], [0.0]])
            h[2] = hl @ hz @ dz
        return e

    return error


def scaled_odometry_factor(
    i: int, delta: ArrayLike, noise: OdometryNoise, scale: float
) -> gtsam.CustomFactor:
    """The link X(i) -> X(i+1) of one odometry increment whose length is scaled by the
    state S(0); its noise is the increment's at ``scale`` (the state's initial value)."""
    d = np.asarray(delta, np.float64)
    j = np.diag([1.0, 1.0, -_DEG])
    cov = j @ increment_covariance(_scale_translation(d, scale), noise) @ j.T
    return gtsam.CustomFactor(_noise(cov, None), [X(i), X(i + 1), S(0)],
                              _scaled_between_error(d))  # fmt: skip


def _scale_translation(delta: F64, scale: float) -> F64:
    if scale == 1.0:
        return delta
    out = np.array(delta, np.float64)
    out[:2] *= scale
    return out


def _robust(config: SmootherConfig, robust: bool | None) -> bool:
    """Kernels on measurements: with the LM optimizer (GNC weighs plain Gaussians)."""
    return config.optimizer == "lm" if robust is None else robust


def mode_factor(
    i: int, mode: VolumeMode, config: SmootherConfig, robust: bool | None = None
) -> gtsam.PriorFactorPose2:
    """A prior on X(i) at a volume mode (robust kernel unless GNC weighs it)."""
    cov = world_cov_to_local(mode.pose, _floored(mode.covariance, config))
    kern = _kernel(config.robust, config.robust_k) if _robust(config, robust) else None
    return gtsam.PriorFactorPose2(X(i), pose_to_gtsam(mode.pose), _noise(cov, kern))


def gps_factor(
    i: int, fix: GpsFix2, config: SmootherConfig, robust: bool | None = None
) -> gtsam.PoseTranslationPrior2D:
    """A world-frame translation prior on X(i) at a GPS fix (Huber unless GNC weighs it)."""
    xy, cov = fix
    c = np.asarray(cov, np.float64)[:2, :2] * config.gps_inflation**2
    kern = _kernel("huber", config.gps_robust_k) if _robust(config, robust) else None
    return gtsam.PoseTranslationPrior2D(
        X(i), gtsam.Point2(*np.asarray(xy, np.float64)), _noise(c, kern)
    )


def _valid_fixes(gps: Sequence[GpsFix2 | None]) -> list[tuple[int, F64, F64]]:
    """(frame, xy, covariance) of the fixes with a finite position."""
    out = []
    for i, fix in enumerate(gps):
        if fix is not None:
            xy = np.asarray(fix[0], np.float64)
            if np.all(np.isfinite(xy)):
                out.append((i, xy, np.asarray(fix[1], np.float64)))
    return out


_ErrorFn = Callable[[gtsam.CustomFactor, gtsam.Values, Any], F64]


def _gps_bias_error(z: F64) -> _ErrorFn:
    """The error of a fix ``z`` given X(i) and its bias B(j): ``t(X) + B - z`` (with
    Jacobians: the translation moves with the pose's rotation of its local tangent)."""

    def error(this: gtsam.CustomFactor, v: gtsam.Values, h: Any) -> F64:
        keys = this.keys()
        p, b = v.atPose2(keys[0]), v.atPoint2(keys[1])
        if h is not None:
            c, s = np.cos(p.theta()), np.sin(p.theta())
            h[0] = np.array([[c, -s, 0.0], [s, c, 0.0]])
            h[1] = np.eye(2)
        return np.array([p.x(), p.y()]) + np.asarray(b, np.float64) - z

    return error


def _markov_error(phi: float) -> _ErrorFn:
    """The error ``B(j+1) - phi * B(j)`` of a first-order Gauss-Markov bias."""

    def error(this: gtsam.CustomFactor, v: gtsam.Values, h: Any) -> F64:
        keys = this.keys()
        b0, b1 = np.asarray(v.atPoint2(keys[0])), np.asarray(v.atPoint2(keys[1]))
        if h is not None:
            h[0] = -phi * np.eye(2)
            h[1] = np.eye(2)
        return b1 - phi * b0

    return error


def gps_bias_factors(
    gps: Sequence[GpsFix2 | None],
    times_s: ArrayLike,
    config: SmootherConfig,
    robust: bool | None = None,
) -> tuple[list[gtsam.NonlinearFactor], list[gtsam.NonlinearFactor], list[tuple[int, F64, F64]]]:
    """GPS with a correlated error (``gps_model="bias"``): per frame with a fix, a bias
    B(j) (ENU m) and a factor ``t(X(i)) + B(j) = fix`` under the fix's white share of its
    variance (Huber unless GNC weighs it); the biases are a first-order Gauss-Markov
    process (correlation time ``gps_bias_tau_s``, the rest of each fix's variance as its
    stationary variance): a zero-mean prior on the first, ``B(j+1) = phi B(j) + w``
    between consecutive fixes. Returns (the bias chain's factors, the fix factors, the
    fixes with a finite position, ``_valid_fixes``: bias j is the j-th of them)."""
    t = np.asarray(times_s, np.float64)
    chain: list[gtsam.NonlinearFactor] = []
    fixes: list[gtsam.NonlinearFactor] = []
    kern = _kernel("huber", config.gps_robust_k) if _robust(config, robust) else None
    w = config.gps_white_share
    t_prev = 0.0
    valid = _valid_fixes(gps)
    for j, (i, xy, full_cov) in enumerate(valid):
        cov = full_cov[:2, :2]
        white = gtsam.noiseModel.Gaussian.Covariance(np.ascontiguousarray(w * cov))
        noise = white if kern is None else gtsam.noiseModel.Robust.Create(kern, white)
        fixes.append(gtsam.CustomFactor(noise, [X(i), B(j)], _gps_bias_error(xy)))
        bias_cov = np.ascontiguousarray((1.0 - w) * cov)
        if j == 0:
            chain.append(gtsam.PriorFactorPoint2(
                B(0), np.zeros(2), gtsam.noiseModel.Gaussian.Covariance(bias_cov)))  # fmt: skip
        else:
            phi = float(np.exp(-max(t[i] - t_prev, 0.0) / config.gps_bias_tau_s))
            step = gtsam.noiseModel.Gaussian.Covariance(
                np.ascontiguousarray(max(1.0 - phi * phi, 1e-9) * bias_cov)
            )
            chain.append(gtsam.CustomFactor(step, [B(j - 1), B(j)], _markov_error(phi)))
        t_prev = float(t[i])
    return chain, fixes, valid


_BREAK = OdometryNoise(0.0, 1e3, 1e3, 0.0, 0.0)  # a link that ties nothing


def _increments(
    deltas: Sequence[ArrayLike | None],
    config: SmootherConfig,
    noise: SensorNoise,
    motions: Sequence[ArrayLike | None] | None = None,
    breaks: Sequence[bool] | None = None,
    scale: float = 1.0,
) -> list[tuple[F64, OdometryNoise, bool]]:
    """Each link's increment, noise and whether it is odometry: the odometry (its
    translation times ``scale``); without it the filter's velocity increment
    (``motions``) under the loose ``velocity`` noise; without either the last increment
    under inflated noise; a ``breaks`` link (the filter was relocalized there: the
    camera's past and present do not join) ties nothing (1 km std)."""
    out = []
    last = np.zeros(3)
    for i, d in enumerate(deltas):
        m = motions[i] if motions is not None else None
        if breaks is not None and breaks[i]:
            out.append((np.zeros(3), _BREAK, False))
        elif d is not None:
            last = _scale_translation(np.asarray(d, np.float64), scale)
            out.append((last, noise.odometry, True))
        elif m is not None:
            last = np.asarray(m, np.float64)
            out.append((last, config.velocity, False))
        else:
            out.append((last, scaled_noise(noise.odometry, noise.no_odometry_inflation), False))
    return out


def estimates_scale(config: SmootherConfig) -> bool:
    """Whether the graph carries the odometry scale state S(0): ``odometry_scale`` says
    "estimate" and the optimizer is LM (GNC cannot copy the Python factors it needs)."""
    return config.odometry_scale == "estimate" and config.optimizer == "lm"


def build_graph(
    initial: ArrayLike,
    deltas: Sequence[ArrayLike | None],
    modes: Sequence[Sequence[VolumeMode]],
    gps: Sequence[GpsFix2 | None] | None = None,
    config: SmootherConfig = SmootherConfig(),
    selection: Sequence[int] | None = None,
    motions: Sequence[ArrayLike | None] | None = None,
    breaks: Sequence[bool] | None = None,
    noise: SensorNoise | None = None,
    times_s: ArrayLike | None = None,
    odometry_scale: float = 1.0,
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, int]:
    """The factor graph and initial values of a sequence of N frames: ``initial`` poses
    ``[N x 3]``, N-1 increments, per frame a list of modes (best first, may be empty) of
    which ``selection[i]`` (default 0) is used, optional per-frame GPS fixes, and for
    links without odometry an optional motion increment (``_increments``); ``noise``: the
    run's odometry noise (``filters.motion.SensorNoise``); ``times_s``: the frames' times
    (the GPS bias model needs them; without, the fixes are "inflated");
    ``odometry_scale``: the filter's estimate of the odometry's scale factor, the initial
    value of the state S(0) (``estimates_scale``, with its prior; only when some link is
    odometry) or the fixed factor of every odometry increment. Factor order: the anchor,
    the N-1 motion links, the scale prior and the GPS bias chain (the known inliers of
    GNC, their number returned third), then the measurements."""
    init = np.asarray(initial, np.float64).reshape(-1, 3)
    n = len(init)
    if len(deltas) != n - 1 or len(modes) != n:
        raise ValueError(f"{n} frames need {n - 1} increments and {n} mode lists")
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    xyt = to_gtsam_xyt(init)
    for i in range(n):
        values.insert(X(i), gtsam.Pose2(*xyt[i]))
    s = config.anchor_sigma
    graph.add(
        gtsam.PriorFactorPose2(
            X(0), gtsam.Pose2(*xyt[0]), gtsam.noiseModel.Diagonal.Sigmas(np.array([s, s, s]))
        )
    )
    scale_state = estimates_scale(config) and any(d is not None for d in deltas)
    links = _increments(deltas, config, noise or SensorNoise(), motions, breaks, odometry_scale)
    for i, (d, link_noise, odometric) in enumerate(links):
        if scale_state and odometric:
            raw = np.asarray(deltas[i], np.float64)
            graph.add(scaled_odometry_factor(i, raw, link_noise, odometry_scale))
        else:
            graph.add(odometry_factor(i, d, link_noise))
    if scale_state:
        values.insert(S(0), np.array([odometry_scale]))
        graph.add(gtsam.PriorFactorVector(
            S(0), np.array([1.0]),
            gtsam.noiseModel.Isotropic.Sigma(1, config.odometry_scale_sigma),
        ))  # fmt: skip
    fixes: list[gtsam.NonlinearFactor] = []
    if gps is not None and config.gps_model == "bias" and times_s is not None:
        chain, fixes, valid = gps_bias_factors(gps, times_s, config)
        for f in chain:
            graph.add(f)
        for j, (i, xy, _) in enumerate(valid):  # its fix's offset from the guess
            values.insert(B(j), xy - init[i, :2])
    elif gps is not None:
        fixes = [gps_factor(i, (xy, cov), config) for i, xy, cov in _valid_fixes(gps)]
    known = graph.size()
    for i, ms in enumerate(modes):
        if ms:
            j = 0 if selection is None else selection[i]
            graph.add(mode_factor(i, ms[j], config))
    for f in fixes:
        graph.add(f)
    return graph, values, known


def _poses(values: gtsam.Values) -> F64:
    return from_gtsam_xyt(gtsam.utilities.extractPose2(values))


def _log_prior(mode: VolumeMode, cov: F64) -> float:
    """A mixture component's log weight and Gaussian normalizer: ``log w - log det / 2``
    (``cov`` its floored covariance), what separates the components of one frame beyond
    their residuals."""
    return float(mode.log_weight - 0.5 * np.log(np.linalg.det(cov)))


def select_modes(
    poses: ArrayLike, modes: Sequence[Sequence[VolumeMode]], config: SmootherConfig
) -> list[int]:
    """Max-mixture selection: per frame, of all its modes, the one maximizing
    weight * N(pose; mode, cov)."""
    p = np.asarray(poses, np.float64)
    out = []
    for i, ms in enumerate(modes):
        if not ms:
            out.append(0)
            continue
        scores = []
        for m in ms:
            cov = _floored(m.covariance, config)
            d = np.array([*(p[i, :2] - m.pose[:2]), float(yaw_difference(p[i, 2], m.pose[2]))])
            m2 = float(d @ np.linalg.solve(cov, d))
            scores.append(_log_prior(m, cov) - 0.5 * m2)
        out.append(int(np.argmax(scores)))
    return out


@dataclass(frozen=True)
class SmoothResult:
    poses: F64  # [N x 3] (x_m, y_m, yaw_deg)
    covariances: F64 | None  # [N x 3 x 3] world (x_m, y_m, yaw_deg), when asked for
    selection: list[int]  # the mode used per frame
    error: float  # final graph error
    rounds: int  # LM solves (1 for "mode")
    odometry_scale: float = 1.0  # the odometry's scale factor: estimated (S(0)) or as given


def _optimize(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, config: SmootherConfig, known: int
) -> tuple[gtsam.Values, F64 | None]:
    """The optimized values and, for GNC, the final weight of every factor."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.max_iterations)
    params.setRelativeErrorTol(config.relative_error_tol)
    params.setAbsoluteErrorTol(0.0)
    if config.optimizer == "lm":
        return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize(), None
    # GNC with the truncated least squares loss: the anchor, the motion links and the GPS
    # bias chain (the first ``known`` factors, build_graph) are known inliers; a
    # measurement whose whitened residual stays beyond the chi-square quantile gets weight
    # 0 (a 40-frame GPS jump).
    gnc = gtsam.GncLMParams(params)
    gnc.setLossType(gtsam.GncLossType.TLS)
    gnc.setKnownInliers(list(range(known)))
    opt = gtsam.GncLMOptimizer(graph, values, gnc)
    opt.setInlierCostThresholdsAtProbability(config.gnc_inlier_probability)
    result = opt.optimize()
    return result, np.asarray(opt.getWeights(), np.float64)


def marginal_covariances(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, weights: F64 | None = None
) -> F64:
    """Per pose, the world ``[3 x 3]`` (x_m, y_m, yaw_deg) marginal covariance of the
    graph linearized at ``values`` (GTSAM's Marginals, Cholesky); with GNC ``weights``,
    of the graph without the factors it rejected (weight < 0.5)."""
    g = graph
    if weights is not None:
        g = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            if weights[i] >= 0.5:
                g.add(graph.at(i))
    marg = gtsam.Marginals(g, values)
    poses = _poses(values)
    return np.stack(
        [local_cov_to_world(poses[i], marg.marginalCovariance(X(i))) for i in range(len(poses))]
    )


def mixture_cost(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    modes: Sequence[Sequence[VolumeMode]],
    selection: Sequence[int],
    config: SmootherConfig,
) -> float:
    """The max-mixture's negative log-likelihood at ``values`` with ``selection`` (up to a
    constant): the graph's error (motion links, GPS, the selected modes under their
    kernel) plus each selected component's ``-log weight + log det(cov) / 2``, the terms
    by which the components of one frame differ beyond their residuals."""
    cost = float(graph.error(values))
    for ms, j in zip(modes, selection, strict=True):
        if ms:
            cost -= _log_prior(ms[j], _floored(ms[j].covariance, config))
    return cost


def _solve_mixture(
    initial: F64,
    deltas: Sequence[ArrayLike | None],
    modes: Sequence[Sequence[VolumeMode]],
    gps: Sequence[GpsFix2 | None] | None,
    config: SmootherConfig,
    sel: list[int],
    args: tuple[Any, ...],
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, F64 | None, list[int], int]:
    """LM from ``initial`` with the first selection ``sel``; for "max_mixture" re-select
    and re-solve until the selection is stable. (graph, values, GNC weights, selection,
    solves)."""
    graph, values, known = build_graph(initial, deltas, modes, gps, config, sel, *args)
    result, weights = _optimize(graph, values, config, known)
    rounds = 1
    if config.measurement == "max_mixture":
        for _ in range(config.max_mixture_iterations):
            new = select_modes(_poses(result), modes, config)
            if new == sel:
                break
            sel = new
            graph, _, known = build_graph(initial, deltas, modes, gps, config, sel, *args)
            result, weights = _optimize(graph, result, config, known)
            rounds += 1
    return graph, result, weights, sel, rounds


def smooth_batch(
    initial: ArrayLike,
    deltas: Sequence[ArrayLike | None],
    modes: Sequence[Sequence[VolumeMode]],
    gps: Sequence[GpsFix2 | None] | None = None,
    config: SmootherConfig = SmootherConfig(),
    covariances: bool = False,
    motions: Sequence[ArrayLike | None] | None = None,
    breaks: Sequence[bool] | None = None,
    noise: SensorNoise | None = None,
    times_s: ArrayLike | None = None,
    odometry_scale: float = 1.0,
) -> SmoothResult:
    """Offline batch Levenberg-Marquardt over the whole sequence, initialized from
    ``initial`` (the filter's estimates; ``odometry_scale`` its odometry scale factor).
    See ``build_graph`` for the inputs; the
    max-mixture uses every mode given per frame, its first selection as
    ``config.mixture_start`` says ("both": the solution of lower ``mixture_cost``)."""
    init = np.asarray(initial, np.float64).reshape(-1, 3)
    args = (motions, breaks, noise, times_s, odometry_scale)
    starts: list[list[int]] = [[0] * len(modes)]
    if config.measurement == "max_mixture" and config.mixture_start != "top":
        at_init = select_modes(init, modes, config)
        if config.mixture_start == "initial":
            starts = [at_init]
        elif at_init != starts[0]:  # "both"; the same start twice is one solve
            starts.append(at_init)
    best: tuple[float, Any] | None = None
    rounds = 0
    for sel in starts:
        sol = _solve_mixture(init, deltas, modes, gps, config, sel, args)
        rounds += sol[4]
        cost = mixture_cost(sol[0], sol[1], modes, sol[3], config) if len(starts) > 1 else 0.0
        if best is None or cost < best[0]:
            best = (cost, sol)
    assert best is not None
    graph, result, weights, sel, _ = best[1]
    covs = None
    if covariances:
        covs = config.covariance_scale * marginal_covariances(graph, result, weights)
    scale = float(result.atVector(S(0))[0]) if result.exists(S(0)) else odometry_scale
    return SmoothResult(_poses(result), covs, sel, float(graph.error(result)), rounds, scale)
