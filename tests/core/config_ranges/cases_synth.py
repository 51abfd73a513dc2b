"""The synthetic data's configs' ranges: the dataset, the sequence, its world,
trajectory, pinhole camera and appearance. The cases that tests/core/config_ranges/test_ranges.py
runs."""

from __future__ import annotations

import math

from sequences.synth import DatasetConfig, SynthConfig, TrajectoryConfig, WorldConfig
from sequences.synth.render import Appearance, PinholeCamera

CONFIGS = (DatasetConfig, SynthConfig, TrajectoryConfig, WorldConfig, PinholeCamera, Appearance)

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    DatasetConfig: [
        {"sequences": 1},
        {"heldout_sequences": -1},
        {"frames_per_sequence": 0},
        {"width": 15},
        {"height": 7},
        {"variations": ()},
        {"variations": ("clean", "hail")},
        {"val_fraction": -0.1},
        {"val_fraction": 0.9, "sequences": 2},  # none to train
        {"heldout_fraction": 1.0},
        {"heldout_fraction": 0.0},  # 6 held-out sequences
        {"heldout_buffer_m": -1.0},
    ],
    SynthConfig: [
        {"width": 15},
        {"height": 0},
        {"max_distance_m": 0.0},
    ],
    TrajectoryConfig: [
        {"travel_modes": ()},
        {"travel_modes": ("drive", "fly")},
        {"travel_weights": (1.0,)},
        {"travel_weights": (0.0, 0.0)},
        {"travel_weights": (-1.0, 2.0)},
        {"drive_speed_mps": (0.0, 15.0)},
        {"walk_speed_mps": (2.0, 1.0)},
        {"spacing_m": (2.0, math.inf)},
        {"camera_height_m": (-2.0, 2.6)},
        {"spacing_jitter": 1.0},
        {"heading_jitter_deg": -1.0},
        {"lateral_step_m": math.nan},
        {"straight_bias": math.inf},
        {"min_component_m": -1.0},
    ],
    WorldConfig: [
        {"resolution_m": 0.0},
        {"building_height_range_m": (25.0, 8.0)},
        {"building_height_range_m": (0.0, 8.0)},
        {"level_height_m": 0.0},
        {"missing_in_world": 1.1},
        {"unmapped_in_world": -0.1},
        {"cars_per_100m": -1.0},
        {"people_per_100m": math.nan},
        {"bins_per_100m": -0.5},
        {"forest_tree_spacing_m": 0.0},
        {"tree_row_spacing_m": -8.0},
        {"keep_clear_m": -0.1},
        {"margin_m": -1.0},
    ],
    PinholeCamera: [
        {"width": 15},
        {"hfov_deg": 151.0},
        {"pitch_deg": math.nan},
        {"roll_deg": -31.0},
        {"D": (0.1, 0.0, 0.0)},
        {"D": (0.1, math.nan, 0.0, 0.0)},
    ],
    Appearance: [
        {"sun_elevation_deg": 91.0},
        {"sun_azimuth_deg": math.inf},
        {"ambient": -0.1},
        {"diffuse": -0.1},
        {"haze_m": 0.0},
        {"exposure": 0.0},
        {"noise_sigma": -1.0},
        {"lit_windows": 1.5},
        {"sky_zenith": (92.0, 138.0)},
    ],
}

GOOD = {
    DatasetConfig: [
        {"sequences": 2, "heldout_sequences": 0, "frames_per_sequence": 1},
        {"width": 16, "height": 8, "variations": ("fog",), "val_fraction": 0.0},
        {"heldout_sequences": 0, "heldout_fraction": 0.0, "heldout_buffer_m": 0.0},
        {"sequences": 3, "val_fraction": 0.5, "heldout_fraction": 0.99},
    ],
    SynthConfig: [
        {"width": 16, "height": 8, "max_distance_m": 1.0},
    ],
    TrajectoryConfig: [
        {"travel_modes": ("walk",), "travel_weights": (1.0,)},
        {"travel_weights": (0.0, 1.0), "camera_height_m": (1.5, 1.5)},
        {"spacing_jitter": 0.0, "heading_jitter_deg": 0.0, "lateral_step_m": 0.0},
        {"straight_bias": -2.0, "min_component_m": 0.0},
    ],
    WorldConfig: [
        {"missing_in_world": 1.0, "unmapped_in_world": 1.0},
        {"missing_in_world": 0.0, "unmapped_in_world": 0.0, "cars_per_100m": 0.0},
        {"building_height_range_m": (8.0, 8.0), "keep_clear_m": 0.0},
    ],
    PinholeCamera: [
        {"width": 16, "height": 8, "hfov_deg": 150.0, "pitch_deg": -30.0},
        {"roll_deg": 30.0, "D": (-0.05, 0.01, 0.0, 0.0, 0.001)},
    ],
    Appearance: [
        {"sun_elevation_deg": -90.0, "ambient": 0.0, "diffuse": 0.0},
        {"noise_sigma": 0.0, "lit_windows": 1.0, "exposure": 0.01},
    ],
}
