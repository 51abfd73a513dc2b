"""ModelConfig's ranges: the cases that tests/core/config_ranges/test_ranges.py runs."""

from __future__ import annotations

import math

from rho_track.model.configs import ModelConfig

CONFIGS = (ModelConfig,)

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    ModelConfig: [
        {"view_width": 7},
        {"view_height": 0},
        {"latent_dim": 0},
        {"latent_dim": 12},  # GroupNorm(8, 12) of the BEV net
        {"matching_dim": 0},
        {"num_depth_bins": 1},
        {"bev_net_layers": -1},
        {"map_embed_dim": 0},
        {"bev_resolution_m": 0.0},
        {"tile_half_size_m": -1.0},
        {"depth_max_m": math.inf},
        {"depth_min_m": 0.0},
        {"num_rotations_train": 0},
        {"num_rotations_eval": 6},
        {"pinhole_hfov_deg": 180.0},
        {"pinhole_hfov_deg": math.nan},
        {"init_log_temperature": math.inf},
        {"encoder_channels": (16,)},  # a stem without a stage
        {"encoder_channels": (16, 20)},
        {"map_channels": ()},
        {"map_channels": (0, 16)},
        {"num_views": 0, "architecture": "pinhole"},
    ],
}

GOOD = {
    ModelConfig: [
        {"view_width": 8, "view_height": 8, "num_depth_bins": 2, "matching_dim": 1},
        {"num_rotations_train": 4, "num_rotations_eval": 4, "pinhole_hfov_deg": 179.5},
        {"bev_net_layers": 0, "latent_dim": 12},  # no BEV net: any width
        {"latent_dim": 8, "encoder_channels": (4, 24), "map_channels": (5,)},
        {"encoder": "resnet101_fpn", "encoder_channels": (16,)},  # unused by ResNet
        {"architecture": "raw360", "num_views": 1},
        {"init_log_temperature": -20.0},
    ],
}
