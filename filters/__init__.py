"""Sequential estimation over RHO volumes: particle filter, grid filter, GTSAM smoother.

Poses are ``[..., 3] (x_m, y_m, yaw_deg)`` in the log's ENU frame, compass yaw
(rho_track.geo); odometry increments ``(forward_m, left_m, dyaw_deg)`` come from
``rho_track.geo.between`` on consecutive odometry poses.
"""

from filters.estimates import Estimate, gps_nis, suggest_tile
from filters.factor_graph import (
    SmootherConfig,
    SmoothResult,
    smooth_batch,
    smoother_config,
)
from filters.grid import GridFilter, GridFilterConfig
from filters.likelihood import LikelihoodConfig, VolumeLikelihood, VolumeMode, gps_log_likelihood
from filters.motion import OdometryNoise, SensorNoise, course_log_likelihood
from filters.particle import ParticleFilter, ParticleFilterConfig
from filters.resample import systematic_resample

__all__ = [
    "Estimate",
    "GridFilter",
    "GridFilterConfig",
    "LikelihoodConfig",
    "OdometryNoise",
    "ParticleFilter",
    "ParticleFilterConfig",
    "SensorNoise",
    "SmoothResult",
    "SmootherConfig",
    "VolumeLikelihood",
    "VolumeMode",
    "course_log_likelihood",
    "gps_log_likelihood",
    "gps_nis",
    "smooth_batch",
    "smoother_config",
    "suggest_tile",
    "systematic_resample",
]
