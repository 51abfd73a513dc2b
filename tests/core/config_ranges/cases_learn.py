"""SampleConfig's and TrainConfig's ranges: the cases that
tests/core/config_ranges/test_ranges.py runs."""

from __future__ import annotations

import math

from rho_track.learn.data import SampleConfig
from rho_track.learn.train import TrainConfig

CONFIGS = (SampleConfig, TrainConfig)

REQUIRED = {TrainConfig: {"dataset": "d"}}

DEFAULTS = {
    SampleConfig: {"split": "train"},
    TrainConfig: {"max_steps": -1},  # Lightning's "no limit"
}

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    SampleConfig: [
        {"split": "test"},
        {"variations": ()},
        {"max_offset_m": -0.5},
        {"max_offset_m": math.nan},
        {"seed": -1},
        {"camera": "fisheye"},
        {"pinhole_hfov_deg": (90.0, 60.0)},
        {"pinhole_yaw_deg": 181.0},
    ],
    TrainConfig: [
        {"batch_size": 0},
        {"lr": 0.0},
        {"lr": math.inf},
        {"max_epochs": 0},
        {"max_steps": 0},
        {"max_steps": -2},
        {"max_time_min": 0.0},
        {"patience": -1},
        {"val_frames": 0},
        {"max_offset_m": -1.0},
        {"seed": -1},
        {"val_seed": -3},
        {"num_workers": -1},
        {"threads": 0},
        {"limit_train_batches": 0},
        {"pinhole_fraction": 1.5},
        {"pinhole_hfov_deg": (0.0, 90.0)},
        {"pinhole_hfov_deg": (60.0, 180.0)},
        {"preset": "huge"},
        {"devices": "0"},
        {"devices": "two"},
        {"variations": "clean,hail"},
    ],
}

GOOD = {
    SampleConfig: [
        {"split": "heldout", "max_offset_m": 0.0, "seed": 0},
        {"pinhole_hfov_deg": (120.0, 120.0), "pinhole_yaw_deg": 0.0, "pinhole_tilt_deg": 0.0},
    ],
    TrainConfig: [
        {"batch_size": 1, "max_epochs": 1, "max_steps": 1, "patience": 0, "val_frames": 1},
        {"max_epochs": -1, "max_time_min": 0.5, "threads": 1, "limit_train_batches": 1},
        {"max_offset_m": 0.0, "seed": 0, "val_seed": 0, "num_workers": 0},
        {"pinhole_fraction": 1.0, "pinhole_hfov_deg": (1.0, 179.0), "preset": "paper"},
        {"devices": "-1", "variations": "clean,fog"},
        {"devices": "2", "val_frames": None, "variations": "clean"},
    ],
}
