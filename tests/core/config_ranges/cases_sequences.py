"""The sequence layer's configs' ranges: visual odometry, datasets of logs,
simulated GPS and odometry noise. The cases that tests/core/config_ranges/test_ranges.py runs."""

from __future__ import annotations

import math

from sequences.log_dataset import LogDatasetConfig
from sequences.noise import GpsNoise, OdomNoiseModel
from sequences.visual_odometry import VoConfig

CONFIGS = (VoConfig, LogDatasetConfig, GpsNoise, OdomNoiseModel)

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    VoConfig: [
        {"hfov_deg": 9.0},
        {"width": 63},
        {"max_corners": 39},  # below min_inliers (40)
        {"corner_quality": 0.0},
        {"corner_quality": 1.5},
        {"min_distance_px": -1.0},
        {"max_fb_error_px": 0.0},
        {"ransac_px": math.nan},
        {"min_parallax_px": -0.1},
        {"scale_windows": 0},
        {"default_step_m": 0.0},
        {"view_yaws_deg": ()},
        {"view_yaws_deg": (0.0, 270.0)},
        {"equalize": "always"},
    ],
    LogDatasetConfig: [
        {"stride": 0},
        {"val_fraction": 1.0},
        {"width": 300, "height": 100},
        {"pinhole_width": 15},
        {"seed": -1},
    ],
    GpsNoise: [
        {"bias_sigma_m": (10.0, 5.0)},
        {"white_sigma_m": (-1.0, 3.0)},
        {"outlier_m": (30.0, math.inf)},
        {"bias_tau_s": 0.0},
        {"outlier_prob": 1.01},
        {"vertical_sigma_m": -5.0},
    ],
    OdomNoiseModel: [
        {"scale_error": (0.01, 1.0)},
        {"heading_sigma_deg": (math.nan, 1.0)},
        {"translation_sigma": -0.01},
        {"translation_sigma_m": -0.1},
        {"heading_sigma_per_deg": -0.1},
    ],
}

GOOD = {
    VoConfig: [
        {"hfov_deg": 10.0, "width": 64, "min_inliers": 8, "max_corners": 8},
        {"corner_quality": 1.0, "min_distance_px": 0.0, "min_parallax_px": 0.0},
        {"scale_window": 2, "scale_windows": 1, "max_skip": 1},
        {"view_yaws_deg": (180.0,), "equalize": "off"},
    ],
    LogDatasetConfig: [
        {"stride": 1, "width": 16, "height": 8, "val_fraction": 0.99},
        {"pinhole_width": 16, "pinhole_height": 8, "seed": 0},
    ],
    GpsNoise: [
        {"bias_sigma_m": (0.0, 0.0), "white_sigma_m": (2.0, 2.0)},
        {"outlier_prob": 1.0, "outlier_m": (0.0, 0.0), "vertical_sigma_m": 0.0},
    ],
    OdomNoiseModel: [
        {"scale_error": (0.0, 0.99), "heading_sigma_deg": (0.0, 0.0)},
        {"translation_sigma": 0.0, "heading_sigma_per_deg": 0.0},
    ],
}
