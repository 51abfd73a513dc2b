"""Names the pipeline writes and reads, defined once: track names, the ``/rho/*`` topics
of a result log, and the recall keys of reports (from ``rho_track.metrics``)."""

from __future__ import annotations

from rho_track.metrics import RECALL_KEYS

TRACKS: tuple[str, ...] = ("per_frame", "filtered", "smoothed")  # what localize estimates
GPS_TRACK = "gps"  # the raw fixes as a track (position only): what the localizer gains
REPORT_TRACKS: tuple[str, ...] = (*TRACKS, GPS_TRACK)

LOG_TOPIC = "/rho/log"  # one JSON record: config, counts, timings
STATE_TOPIC = "/rho/state"  # per frame: searching | localized (foxglove.Log / String)
STATES = ("searching", "localized")
PARTICLES_TOPIC = "/rho/particles"  # PosesInFrame, a sample of the filter's particles
LIKELIHOOD_TOPIC = "/rho/likelihood"  # Grid, the filter volume's max over yaw (map frame)
MAP_TOPIC = "/rho/map"  # Grid, the OSM raster around the result (Foxglove results)
TF_TOPIC = "/tf"  # the transform tree map -> odom -> base_link -> camera, gps


def pose_topic(track: str) -> str:
    """PoseInFrame per frame of ``track``, in the log's ENU frame (``map``)."""
    return f"/rho/pose/{track}"


def fix_topic(track: str) -> str:
    """LocationFix per frame of ``track`` (WGS84 through the log's origin)."""
    return f"/rho/fix/{track}"


__all__ = [
    "GPS_TRACK",
    "LIKELIHOOD_TOPIC",
    "LOG_TOPIC",
    "MAP_TOPIC",
    "PARTICLES_TOPIC",
    "RECALL_KEYS",
    "REPORT_TRACKS",
    "STATES",
    "STATE_TOPIC",
    "TF_TOPIC",
    "TRACKS",
    "fix_topic",
    "pose_topic",
]
