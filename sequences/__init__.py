"""Sequence logs (MCAP), importers, and synthetic sequences rendered from OSM.

Public API (docs/ARCHITECTURE.md, Sequence logs):

- :func:`open_log` -> :class:`LogReader`, an iterable of :class:`Frame` in time order with
  ``.meta``, ``.family`` ("foxglove" | "ros2") and ``len()`` (frames, without decoding).
- :class:`LogWriter` (context manager, atomic) and :func:`write_log`.
- :func:`import_mapillary` and :func:`log_info`.
"""

from sequences.frame import CameraInfo, CameraModel, Frame, GpsFix, SequenceMeta
from sequences.importers.mapillary import ImportReport, import_mapillary
from sequences.log.info import LogInfo, format_log_info, log_info
from sequences.log.reader import LogReader, open_log
from sequences.log.schema import FOXGLOVE_TOPICS, METADATA_NAME, ROS2_TOPICS, LogTopics
from sequences.log.writer import LogWriter, write_log
from sequences.noise import ODOM_PRESETS, GpsNoise, OdomNoiseModel

__all__ = [
    "FOXGLOVE_TOPICS",
    "METADATA_NAME",
    "ODOM_PRESETS",
    "ROS2_TOPICS",
    "CameraInfo",
    "CameraModel",
    "Frame",
    "GpsFix",
    "GpsNoise",
    "ImportReport",
    "LogInfo",
    "LogReader",
    "LogTopics",
    "LogWriter",
    "OdomNoiseModel",
    "SequenceMeta",
    "format_log_info",
    "import_mapillary",
    "log_info",
    "open_log",
    "write_log",
]
