"""The localization configs' ranges (the tracking tree): the cases test_ranges.py runs."""

from __future__ import annotations

from rho_track.pipeline.global_search import SearchConfig
from rho_track.pipeline.localize import LocalizeConfig
from rho_track.pipeline.relocalize import RelocalizeConfig
from rho_track.pipeline.sequential import SequentialConfig
from rho_track.pipeline.smoothing import ModesConfig
from rho_track.pipeline.tiles import TileConfig

CONFIGS = (
    LocalizeConfig,
    SequentialConfig,
    TileConfig,
    ModesConfig,
    RelocalizeConfig,
    SearchConfig,
)

DEFAULTS = {LocalizeConfig: {"filter": "particle", "smooth": "gtsam"}}

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    LocalizeConfig: [
        {"filter": "kalman"},
        {"num_rotations": 30},
        {"threads": -1},
        {"particles_topic": -5},
    ],
    SequentialConfig: [{"gps_gate_chi2": 0.0}, {"likelihood_temperature": -3.0}],
    TileConfig: [
        {"max_half_size_m": 4.0},  # below min_half_size_m
        {"step_m": 0.0},
        {"margin_m": -1.0},
        {"per_frame_half_size_m": 0.0},
    ],
    ModesConfig: [{"top": 0}, {"temperature": 0.0}, {"gps_tile": -1}, {"min_mass": 1.5}],
    RelocalizeConfig: [
        {"after": 0},
        {"frames": 1},
        {"margin_nats": -1.0},
        {"motion_chi2": -1.0},
        {"inherit_scale_max_sd": -0.1},
        {"inherit_scale_min_sd": -0.1},
    ],
    SearchConfig: [
        {"pool": 0},
        {"lock_mass": 1.5},
        {"temperature": 0.0},
        {"num_rotations": 2},
        {"hint_radius_m": 0.0},
        {"verify_m": -1.0},
        {"verify_share": 1.5},
        {"lost_veto_m": -1.0},
        {"area": (10.0, 0.0, 5.0, 20.0)},
    ],
}

GOOD = {
    LocalizeConfig: [{"checkpoint_every": 0, "particles_topic": 0, "threads": 0}],
    TileConfig: [{"min_half_size_m": 8.0, "max_half_size_m": 8.0, "jitter_m": 0.0}],
    ModesConfig: [{"top": 1, "local": 0, "gps_tile": 0, "min_mass": 0.0}, {"min_mass": 1.0}],
    RelocalizeConfig: [{"margin_nats": 0.0, "min_frames": 8, "frames": 8}],
    SearchConfig: [
        {"pool": 1, "lock_mass": 1.0, "off_walkable": 0.0},
        {"verify_m": 0.0, "verify_share": 0.0, "area": (0.0, 0.0, 1.0, 1.0), "always": True},
        {"lost_veto_m": 0.0},
    ],
}
