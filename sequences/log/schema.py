"""The MCAP sequence-log schema (docs/ARCHITECTURE.md, Sequence logs), independent of reading
or writing.

- Topic names per family (:class:`LogTopics`), with the defaults of both families.
- The ``rho_track.sequence`` metadata record <-> :class:`~sequences.frame.SequenceMeta`.
- Pose2 <-> quaternion: the orientation of a PoseInFrame is a rotation about z by the ENU
  angle ``theta = radians(90 - yaw_deg)`` (rho_track.geo.yaw_to_enu_angle).
- Family-neutral message records (:class:`ImageMsg`, :class:`CalibrationMsg`,
  :class:`FixMsg`, :class:`PoseMsg`) that both the Foxglove and the ROS 2 decoders produce.
- Builders of Foxglove protobuf messages, for the writer and for output topics
  (``/rho/pose/*``, ``/rho/fix/*``, ``/rho/particles``, ``/rho/likelihood``, ``/rho/map``,
  ``/tf``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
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


FOXGLOVE_TOPICS = LogTopics(
    image="/camera/image",
    calibration="/camera/calibration",
    gps="/gps",
    odom="/odom",
    ground_truth="/ground_truth/pose",
)
# ROS 2 conventions: image_transport's ".../compressed", camera_info beside the image,
# NavSatFix on /gps/fix, nav_msgs/Odometry for odometry and for ground truth.
ROS2_TOPICS = LogTopics(
    image="/camera/image/compressed",
    calibration="/camera/camera_info",
    gps="/gps/fix",
    odom="/odom",
    ground_truth="/ground_truth/odom",
)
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


@dataclass(frozen=True)
class PoseMsg:
    timestamp_ns: int
    frame_id: str
    pose: NDArray[np.float64]  # [3] (x_m, y_m, yaw_deg)


AuxMsg = CalibrationMsg | FixMsg | PoseMsg


# ---------------------------------------------------------------- Foxglove messages


def timestamp_msg(timestamp_ns: int) -> Timestamp:
    s, ns = divmod(int(timestamp_ns), 1_000_000_000)
    return Timestamp(seconds=s, nanos=ns)


def timestamp_ns_of(ts: Timestamp) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def _pose_msg(pose: ArrayLike) -> Pose:
    x, y, yaw = (float(v) for v in np.asarray(pose, np.float64).reshape(3))
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def pose_in_frame_msg(timestamp_ns: int, pose: ArrayLike, frame_id: str) -> PoseInFrame:
    """A Pose2 ``[3] (x_m, y_m, yaw_deg)`` as a foxglove.PoseInFrame."""
    return PoseInFrame(
        timestamp=timestamp_msg(timestamp_ns), frame_id=frame_id, pose=_pose_msg(pose)
    )


def poses_in_frame_msg(timestamp_ns: int, poses: ArrayLike, frame_id: str) -> PosesInFrame:
    """Pose2s ``[N x 3] (x_m, y_m, yaw_deg)`` (e.g. particles) as a foxglove.PosesInFrame."""
    arr = np.asarray(poses, np.float64).reshape(-1, 3)
    return PosesInFrame(
        timestamp=timestamp_msg(timestamp_ns),
        frame_id=frame_id,
        poses=[_pose_msg(p) for p in arr],
    )


def frame_transforms_msg(
    timestamp_ns: int, transforms: Sequence[tuple[str, str, ArrayLike, float]]
) -> FrameTransforms:
    """(parent, child, Pose2 of the child in the parent, z) as one foxglove.FrameTransforms."""
    out = []
    for parent, child, pose, z in transforms:
        p = _pose_msg(pose)
        out.append(FrameTransform(
            timestamp=timestamp_msg(timestamp_ns), parent_frame_id=parent, child_frame_id=child,
            translation=Vector3(x=p.position.x, y=p.position.y, z=float(z)),
            rotation=p.orientation,
        ))  # fmt: skip
    return FrameTransforms(transforms=out)


_GRID_TYPES = {np.dtype(np.uint8): PackedElementField.UINT8,
               np.dtype(np.float32): PackedElementField.FLOAT32}  # fmt: skip


def grid_msg(
    timestamp_ns: int,
    cells: NDArray[np.generic],
    fields: Sequence[str],
    resolution_m: float,
    corner_xy: tuple[float, float],
    frame_id: str = "map",
) -> Grid:
    """A raster ``cells [H x W x C]`` (uint8 or float32; row 0 at the north edge, raster
    order) as a foxglove.Grid in the x-y plane of ``frame_id``: named fields, one per
    channel; Grid rows run along +y, so row 0 of the message is the raster's south row and
    ``corner_xy`` is that row's first cell's outer corner (world m)."""
    a = np.asarray(cells)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.dtype not in _GRID_TYPES or a.shape[2] != len(fields):
        raise ValueError(f"grid cells {a.dtype} {a.shape} do not match fields {list(fields)}")
    _, w, c = a.shape
    size = a.dtype.itemsize
    data = np.ascontiguousarray(a[::-1]).astype(a.dtype.newbyteorder("<"), copy=False)
    return Grid(
        timestamp=timestamp_msg(timestamp_ns), frame_id=frame_id,
        pose=_pose_msg((corner_xy[0], corner_xy[1], 90.0)),  # yaw 90: the grid's x is east
        column_count=w, cell_size=Vector2(x=float(resolution_m), y=float(resolution_m)),
        row_stride=w * c * size, cell_stride=c * size,
        fields=[PackedElementField(name=n, offset=i * size, type=_GRID_TYPES[a.dtype])
                for i, n in enumerate(fields)],
        data=data.tobytes(),
    )  # fmt: skip


def known_covariance(covariance_enu: ArrayLike | None) -> NDArray[np.float64] | None:
    """The row-major 9 values of a fix's ENU covariance to write with type KNOWN, or None
    (to write zeros of type UNKNOWN) when there is none or it is not finite."""
    if covariance_enu is None:
        return None
    cov = np.asarray(covariance_enu, np.float64).reshape(9)
    return cov if bool(np.all(np.isfinite(cov))) else None


def location_fix_msg(
    timestamp_ns: int,
    lat: float,
    lon: float,
    alt: float,
    covariance_enu: ArrayLike | None = None,
    frame_id: str = "gps",
    covariance_type: int = LocationFix.PositionCovarianceType.KNOWN,
) -> LocationFix:
    """A foxglove.LocationFix; ``covariance_enu`` [3 x 3] m^2 (None or not finite: type
    UNKNOWN)."""
    msg = LocationFix(
        timestamp=timestamp_msg(timestamp_ns),
        frame_id=frame_id,
        latitude=float(lat),
        longitude=float(lon),
        altitude=float(alt),
    )
    cov = known_covariance(covariance_enu)
    if cov is None:
        msg.position_covariance.extend([0.0] * 9)
        msg.position_covariance_type = LocationFix.PositionCovarianceType.UNKNOWN
    else:
        msg.position_covariance.extend(cov.tolist())
        msg.position_covariance_type = covariance_type  # type: ignore[assignment]
    return msg


def compressed_image_msg(
    timestamp_ns: int, data: bytes, fmt: str = "jpeg", frame_id: str = "camera"
) -> CompressedImage:
    return CompressedImage(
        timestamp=timestamp_msg(timestamp_ns), frame_id=frame_id, data=data, format=fmt
    )


def camera_calibration_msg(
    timestamp_ns: int,
    width: int,
    height: int,
    K: ArrayLike,
    D: tuple[float, ...] = (),
    frame_id: str = "camera",
) -> CameraCalibration:
    """A foxglove.CameraCalibration of a pinhole camera (``plumb_bob`` distortion: OpenCV
    order k1, k2, p1, p2, k3), P = [K | 0]."""
    k = np.asarray(K, np.float64).reshape(3, 3)
    p = np.zeros((3, 4))
    p[:, :3] = k
    return CameraCalibration(
        timestamp=timestamp_msg(timestamp_ns),
        frame_id=frame_id,
        width=int(width),
        height=int(height),
        distortion_model="plumb_bob",
        D=[float(d) for d in D],
        K=k.reshape(9).tolist(),
        R=np.eye(3).reshape(9).tolist(),
        P=p.reshape(12).tolist(),
    )


def raw_image_msg(
    timestamp_ns: int, image: NDArray[np.generic], encoding: str, frame_id: str = "map"
) -> RawImage:
    """A foxglove.RawImage (e.g. ``mono8``, ``32FC1`` or ``rgb8``) of a C-contiguous array."""
    arr = np.ascontiguousarray(image)
    return RawImage(
        timestamp=timestamp_msg(timestamp_ns),
        frame_id=frame_id,
        width=int(arr.shape[1]),
        height=int(arr.shape[0]),
        encoding=encoding,
        step=int(arr.strides[0]),
        data=arr.tobytes(),
    )


# Foxglove protobuf schemas each role may have, and the decoders to neutral records.
FOXGLOVE_SCHEMAS: dict[str, tuple[str, ...]] = {
    "image": ("foxglove.CompressedImage", "foxglove.RawImage"),
    "calibration": ("foxglove.CameraCalibration",),
    "gps": ("foxglove.LocationFix",),
    "odom": ("foxglove.PoseInFrame",),
    "ground_truth": ("foxglove.PoseInFrame",),
}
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


def decode_foxglove(role: str, data: bytes, schema: str = "") -> ImageMsg | AuxMsg:
    """Protobuf bytes of a role's message (``schema``: its name, for the image role's
    two) -> a neutral record (raises on bad bytes)."""
    if role == "image" and schema == "foxglove.RawImage":
        r = RawImage.FromString(data)
        layout = RawLayout(int(r.width), int(r.height), r.encoding, int(r.step))
        return ImageMsg(timestamp_ns_of(r.timestamp), "raw", r.data, layout)
    return _decode_foxglove(role, data)


def _decode_foxglove(role: str, data: bytes) -> ImageMsg | AuxMsg:
    if role == "image":
        im = CompressedImage.FromString(data)
        return ImageMsg(timestamp_ns_of(im.timestamp), im.format, im.data)
    if role == "calibration":
        c = CameraCalibration.FromString(data)
        if len(c.K) != 9:
            raise ValueError(f"CameraCalibration.K has {len(c.K)} values, expected 9")
        return CalibrationMsg(
            timestamp_ns_of(c.timestamp),
            int(c.width),
            int(c.height),
            np.array(c.K, np.float64).reshape(3, 3),
            tuple(float(d) for d in c.D),
            c.distortion_model,
        )
    if role == "gps":
        f = LocationFix.FromString(data)
        cov = fix_covariance(f.position_covariance, int(f.position_covariance_type))
        return FixMsg(timestamp_ns_of(f.timestamp), f.latitude, f.longitude, f.altitude, cov)
    p = PoseInFrame.FromString(data)
    o = p.pose.orientation
    yaw = quaternion_to_yaw(o.x, o.y, o.z, o.w)
    pose = pose2_array(p.pose.position.x, p.pose.position.y, yaw)
    return PoseMsg(timestamp_ns_of(p.timestamp), p.frame_id, pose)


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
