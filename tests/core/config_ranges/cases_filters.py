"""The filters' and the smoother's config ranges: the cases test_ranges.py runs."""

from __future__ import annotations

from filters import GridFilterConfig, LikelihoodConfig, ParticleFilterConfig, SmootherConfig
from filters.gps_motion import GpsMotionConfig
from filters.motion import OdometryNoise, SensorNoise, VelocityNoise
from filters.trackers import GridTrackerConfig

CONFIGS = (
    ParticleFilterConfig, GridFilterConfig, GridTrackerConfig, SmootherConfig, LikelihoodConfig,
    GpsMotionConfig, OdometryNoise, SensorNoise, VelocityNoise,
)  # fmt: skip

DEFAULTS = {ParticleFilterConfig: {"num_particles": 5000}, SmootherConfig: {"optimizer": "lm"}}

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    ParticleFilterConfig: [
        {"num_particles": 99},
        {"inject_max": 1.5},
        {"inject_fraction": 0.5},  # above inject_max
        {"kidnap_prior": 1.5},
        {"resample_ess_fraction": -0.1},
        {"mode_radius_m": 0.0},
        {"gps_inflation": 0.9},
        {"init_gps_sigma_m": float("nan")},
    ],
    GridFilterConfig: [{"num_yaw_bins": 2}, {"gps_outlier_prob": 2.0}],
    GridTrackerConfig: [{"window_half_m": 0.0}, {"resolution_m": -0.5}],
    SmootherConfig: [
        {"optimizer": "newton"},
        {"measurement": "all"},
        {"robust_k": 0.0},
        {"gnc_inlier_probability": 1.0},
        {"max_iterations": 0},
        {"gps_model": "kalman"},
        {"gps_bias_tau_s": 0.0},
        {"gps_white_share": 1.0},
        {"gps_model": "bias", "optimizer": "gnc"},
    ],
    LikelihoodConfig: [{"temperature": 0.0}, {"outlier_weight": 1.5}],
    GpsMotionConfig: [{"window": 1}, {"course_max_age_s": 0.0}],
    OdometryNoise: [{"sigma_scale": -0.01}],
    SensorNoise: [{"gps_sigma_m": 0.0}, {"no_odometry_inflation": 0.5}],
    VelocityNoise: [{"turn_tau_s": 0.0}, {"sigma_left_m": -1.0}],
}

GOOD = {
    ParticleFilterConfig: [
        {"num_particles": 100, "inject_fraction": 0.3, "inject_max": 0.3},
        {"init_gps_sigma_m": 0.0, "odometry_scale_sigma": 0.0},
    ],
    GridFilterConfig: [{"num_yaw_bins": 4, "gps_outlier_prob": 0.0}],
    SmootherConfig: [
        {"optimizer": "gnc", "max_mixture_iterations": 0, "gps_inflation": 1.0},
        {"gps_model": "bias", "gps_bias_tau_s": 1.0, "gps_white_share": 0.01},
    ],
    LikelihoodConfig: [{"outlier_weight": 0.0}],
    SensorNoise: [{"no_odometry_inflation": 1.0}],
}
