"""Sequence logs (MCAP), importers, and synthetic sequences rendered from OSM.

Public API (DESIGN.md section 4):

- :func:`open_log` -> :class:`LogReader`, an iterable of :class:`Frame` in time order with
  ``.meta``, ``.family`` ("foxglove" | "ros2") and ``len()`` (frames, without decoding).
- :class:`LogWriter` (context manager, atomic) and :func:`write_log`.
- :func:`import_mapillary` and :func:`log_info`.
"""

from .frame import CameraInfo, CameraModel, Frame, GpsFix, SequenceMeta
from .log_info import LogInfo, format_log_info, log_info
from .log_reader import LogReader, open_log
from .log_schema import FOXGLOVE_TOPICS, METADATA_NAME, ROS2_TOPICS, LogTopics
from .log_writer import LogWriter, write_log
from .mapillary import ImportReport, OdomNoise, import_mapillary

__all__ = [
    "FOXGLOVE_TOPICS",
    "METADATA_NAME",
    "ROS2_TOPICS",
    "CameraInfo",
    "CameraModel",
    "Frame",
    "GpsFix",
    "ImportReport",
    "LogInfo",
    "LogReader",
    "LogTopics",
    "LogWriter",
    "OdomNoise",
    "SequenceMeta",
    "format_log_info",
    "import_mapillary",
    "log_info",
    "open_log",
    "write_log",
]
