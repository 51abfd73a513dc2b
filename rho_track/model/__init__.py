"""The RHO model and its stages (one module per stage)."""

from .configs import PRESETS, ModelConfig, make_config
from .matching import exhaustive_scores, score_poses
from .rho import RhoModel, readout, sample_volume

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
