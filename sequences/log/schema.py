"""The MCAP sequence-log contract (docs/ARCHITECTURE.md, Sequence logs): what the readers
and the writers of both families (Foxglove: sequences.log.foxglove and writer; ROS 2:
sequences.log.ros2 and ros2_writer) share.

- Topic names per role (:class:`LogTopics`), with the defaults of both families, and the
  Foxglove schemas each role may have (``FOXGLOVE_SCHEMAS``; the ROS 2 ones are in
  sequences.log.ros2 beside their message definitions).
- The ``rho_track.sequence`` metadata record (its name, keys and format version) <->
  :class:`~sequences.frame.SequenceMeta`.
- Pose2 <-> quaternion: the orientation of a pose is a rotation about z by the ENU angle
  ``theta = radians(90 - yaw_deg)`` (rho_track.geo.yaw_to_enu_angle).
- Family-neutral message records (:class:`ImageMsg`, :class:`CalibrationMsg`,
  :class:`FixMsg`, :class:`PoseMsg`) that the decoders of both families produce.
- A fix's covariance: the ``position_covariance_type`` values (the same in
  foxglove.LocationFix and sensor_msgs/NavSatFix), the covariance a fix states
  (:func:`fix_covariance`) and the one a writer stores (:func:`known_covariance`).
- The size of a JPEG or PNG image from its header.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.config import override
from rho_track.errors import ConfigError
from rho_track.geo import enu_angle_to_yaw, yaw_to_enu_angle
from sequences.frame import CameraModel, SequenceMeta

Family = Literal["foxglove", "ros2"]
METADATA_NAME = "rho_track.sequence"
LOG_FORMAT_VERSION = "1"
_META_KEYS = ("origin_lat", "origin_lon", "camera_model", "camera_height_m", "source", "name")
_RESERVED_KEYS = (*_META_KEYS, "format_version")


# ---------------------------------------------------------------- topics


@dataclass(frozen=True)
class LogTopics:
    """The topic of each role. ``calibration`` and ``ground_truth`` are optional in a log."""

    image: str
    calibration: str
    gps: str
    odom: str
    ground_truth: str

    def roles(self) -> dict[str, str]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


# role: (Foxglove topic, ROS 2 topic). ROS 2 conventions: image_transport's
# ".../compressed", camera_info beside the image, NavSatFix on /gps/fix, nav_msgs/Odometry
# for odometry and for ground truth.
_TOPIC_TABLE = {
    "image": ("/camera/image", "/camera/image/compressed"),
    "calibration": ("/camera/calibration", "/camera/camera_info"),
    "gps": ("/gps", "/gps/fix"),
    "odom": ("/odom", "/odom"),
    "ground_truth": ("/ground_truth/pose", "/ground_truth/odom"),
}
FOXGLOVE_TOPICS = LogTopics(**{role: t[0] for role, t in _TOPIC_TABLE.items()})
ROS2_TOPICS = LogTopics(**{role: t[1] for role, t in _TOPIC_TABLE.items()})
DEFAULT_TOPICS: dict[str, LogTopics] = {"foxglove": FOXGLOVE_TOPICS, "ros2": ROS2_TOPICS}


def resolve_topics(
    family: Family, overrides: LogTopics | Mapping[str, str] | None = None
) -> LogTopics:
    """The family's default topics with ``overrides`` (role -> topic) applied.

    A full :class:`LogTopics` is used as is; an unknown role raises ConfigError.
    """
    if isinstance(overrides, LogTopics):
        return overrides
    return override(DEFAULT_TOPICS[family], dict(overrides or {}))


# ---------------------------------------------------------------- metadata record


def meta_to_record(meta: SequenceMeta) -> dict[str, str]:
    """SequenceMeta -> the string map of the ``rho_track.sequence`` metadata record.

    Floats are written with ``repr`` so they read back bit-exactly; ``extra`` keys are
    stored flat beside the fixed keys.
    """
    clash = sorted(set(meta.extra) & set(_RESERVED_KEYS))
    if clash:
        raise ConfigError(f"SequenceMeta.extra may not use reserved keys {clash}")
    record = {
        "format_version": LOG_FORMAT_VERSION,
        "origin_lat": repr(float(meta.origin_lat)),
        "origin_lon": repr(float(meta.origin_lon)),
        "camera_model": meta.camera_model,
        "camera_height_m": repr(float(meta.camera_height_m)),
        "source": meta.source,
        "name": meta.name,
    }
    record.update({str(k): str(v) for k, v in meta.extra.items()})
    return record


def meta_from_record(record: Mapping[str, str]) -> SequenceMeta:
    """The inverse of :func:`meta_to_record`; raises ValueError on a missing or bad key."""
    missing = [k for k in ("origin_lat", "origin_lon", "camera_model") if k not in record]
    if missing:
        raise ValueError(f"metadata record {METADATA_NAME!r} lacks {missing}")
    model: CameraModel
    if record["camera_model"] == "pinhole":
        model = "pinhole"
    elif record["camera_model"] == "equirectangular":
        model = "equirectangular"
    else:
        raise ValueError(
            f"camera_model {record['camera_model']!r} is neither equirectangular nor pinhole"
        )
    lat, lon = float(record["origin_lat"]), float(record["origin_lon"])
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise ValueError(f"origin ({lat}, {lon}) is not a valid latitude/longitude")
    return SequenceMeta(
        origin_lat=lat,
        origin_lon=lon,
        camera_model=model,
        camera_height_m=float(record.get("camera_height_m", "nan")),
        source=record.get("source", "unknown"),
        name=record.get("name", ""),
        extra={k: v for k, v in record.items() if k not in _RESERVED_KEYS},
    )


# ---------------------------------------------------------------- poses


def yaw_to_quaternion(yaw_deg: float) -> tuple[float, float, float, float]:
    """Compass yaw -> quaternion ``(x, y, z, w)`` of the rotation about z by
    ``theta = radians(90 - yaw)`` (body x forward, y left, z up -> ENU)."""
    half = 0.5 * float(yaw_to_enu_angle(yaw_deg))
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Quaternion ``(x, y, z, w)`` -> compass yaw in [0, 360) of its body x axis.

    Roll and pitch (present in ROS odometry) are ignored: the heading is that of the
    rotated body x axis projected on the horizontal plane.
    """
    theta = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(enu_angle_to_yaw(theta))


def pose2_array(x: float, y: float, yaw_deg: float) -> NDArray[np.float64]:
    return np.array([x, y, yaw_deg], np.float64)


# ---------------------------------------------------------------- neutral records


@dataclass(frozen=True)
class RawLayout:
    """How the bytes of an uncompressed image are laid out (sensor_msgs/Image,
    foxglove.RawImage)."""

    width: int
    height: int
    encoding: str  # rgb8, bgr8, mono8, mono16, bayer_rggb8, yuv422, ... (ROS names)
    step: int  # bytes per row
    big_endian: bool = False


@dataclass(frozen=True)
class ImageMsg:
    timestamp_ns: int
    format: str  # "jpeg" | "png" | a ROS format string | "raw" (uncompressed, see raw)
    data: bytes
    raw: RawLayout | None = None  # set for uncompressed images


@dataclass(frozen=True)
class CalibrationMsg:
    timestamp_ns: int
    width: int
    height: int
    K: NDArray[np.float64]  # [3 x 3]
    D: tuple[float, ...]
    distortion_model: str


@dataclass(frozen=True)
class FixMsg:
    timestamp_ns: int
    lat: float
    lon: float
    alt: float
    covariance_enu: NDArray[np.float64]  # [3 x 3] m^2

    @property
    def has_position(self) -> bool:
        """False for a fix without a position (NaN, e.g. a NavSatFix with STATUS_NO_FIX)."""
        return bool(np.isfinite(self.lat) and np.isfinite(self.lon))


@dataclass(frozen=True)
class PoseMsg:
    timestamp_ns: int
    frame_id: str
    pose: NDArray[np.float64]  # [3] (x_m, y_m, yaw_deg)


AuxMsg = CalibrationMsg | FixMsg | PoseMsg


# ---------------------------------------------------------------- Foxglove schemas

# The Foxglove protobuf schemas each role may have.
FOXGLOVE_SCHEMAS: dict[str, tuple[str, ...]] = {
    "image": ("foxglove.CompressedImage", "foxglove.RawImage"),
    "calibration": ("foxglove.CameraCalibration",),
    "gps": ("foxglove.LocationFix",),
    "odom": ("foxglove.PoseInFrame",),
    "ground_truth": ("foxglove.PoseInFrame",),
}


# ---------------------------------------------------------------- fix covariance

# position_covariance_type of foxglove.LocationFix and sensor_msgs/NavSatFix (same values)
COVARIANCE_UNKNOWN, COVARIANCE_APPROXIMATED, COVARIANCE_DIAGONAL_KNOWN, COVARIANCE_KNOWN = range(4)


def fix_covariance(values: ArrayLike, covariance_type: int) -> NDArray[np.float64]:
    """The [3 x 3] ENU covariance (m^2) a fix states: NaN where its type says unknown (or
    it has not 9 values), the diagonal alone for DIAGONAL_KNOWN; APPROXIMATED and KNOWN
    as given."""
    flat = np.asarray(values, np.float64).reshape(-1)
    if flat.size != 9 or covariance_type == COVARIANCE_UNKNOWN:
        return np.full((3, 3), np.nan)
    cov = flat.reshape(3, 3)
    if covariance_type == COVARIANCE_DIAGONAL_KNOWN:
        return np.diag(np.diag(cov))
    return cov


def known_covariance(covariance_enu: ArrayLike | None) -> NDArray[np.float64] | None:
    """The row-major 9 values of a fix's ENU covariance to write with type KNOWN, or None
    (to write zeros of type UNKNOWN) when there is none or it is not finite."""
    if covariance_enu is None:
        return None
    cov = np.asarray(covariance_enu, np.float64).reshape(9)
    return cov if bool(np.all(np.isfinite(cov))) else None


# ---------------------------------------------------------------- image headers


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG or PNG header without decoding; None if unreadable."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] != b"\xff\xd8":
        return None
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                return None
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return (int(w), int(h)) if w > 0 and h > 0 else None
        if length < 2:
            return None
        i += 2 + length
    return None
