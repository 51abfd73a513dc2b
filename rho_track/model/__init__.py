"""The RHO model and its stages (one module per stage)."""

from rho_track.model.configs import PRESETS, ModelConfig, make_config
from rho_track.model.matching import exhaustive_scores, score_poses
from rho_track.model.rho import RhoModel, readout, sample_volume

__all__ = [
    "PRESETS",
    "ModelConfig",
    "RhoModel",
    "exhaustive_scores",
    "make_config",
    "readout",
    "sample_volume",
    "score_poses",
]
