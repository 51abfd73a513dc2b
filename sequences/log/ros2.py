"""ROS 2 input (profile ros2, cdr encoding) without ROS installed, through mcap-ros2-support.

Roles and the message types each may have:

- image: sensor_msgs/msg/CompressedImage, or sensor_msgs/msg/Image (raw, common
  encodings: sequences.log.images);
- calibration: sensor_msgs/msg/CameraInfo (optional);
- gps: sensor_msgs/msg/NavSatFix (STATUS_NO_FIX is no fix; the covariance as its type
  says: unknown, diagonal known, approximated or known);
- odom: nav_msgs/msg/Odometry, geometry_msgs/msg/PoseStamped or PoseWithCovarianceStamped
  (the pose), or tf2_msgs/msg/TFMessage (/tf: the ``odom -> base_link`` transform, or
  ``odom -> base_footprint``);
- ground_truth: nav_msgs/msg/Odometry, PoseStamped or PoseWithCovarianceStamped in the
  log's ENU "map" frame (optional).

Timestamps are the messages' ``header.stamp``. The message definitions below are the
standard ones (ROS 2 Humble, comments dropped) in the concatenated form that rosbag2 writes
into MCAP schema records; tests write logs with them and read those back with rosbags.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from sequences.log import schema as msgs

Decoded = list[msgs.ImageMsg | msgs.AuxMsg]  # what one message decodes to

_SEP = "=" * 80

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
_NAVSAT_STATUS = (
    "int8 STATUS_NO_FIX = -1\nint8 STATUS_FIX = 0\nint8 STATUS_SBAS_FIX = 1\n"
    "int8 STATUS_GBAS_FIX = 2\nint8 status\n"
    "uint16 SERVICE_GPS = 1\nuint16 SERVICE_GLONASS = 2\nuint16 SERVICE_COMPASS = 4\n"
    "uint16 SERVICE_GALILEO = 8\nuint16 service\n"
)


def _concat(main: str, deps: dict[str, str]) -> str:
    parts = [main]
    for name, text in deps.items():
        parts.append(f"{_SEP}\nMSG: {name}\n{text}")
    return "\n".join(parts)


COMPRESSED_IMAGE_DEF = _concat(
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME},
)
NAVSATFIX_DEF = _concat(
    "uint8 COVARIANCE_TYPE_UNKNOWN = 0\nuint8 COVARIANCE_TYPE_APPROXIMATED = 1\n"
    "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN = 2\nuint8 COVARIANCE_TYPE_KNOWN = 3\n"
    "std_msgs/Header header\nsensor_msgs/NavSatStatus status\nfloat64 latitude\n"
    "float64 longitude\nfloat64 altitude\nfloat64[9] position_covariance\n"
    "uint8 position_covariance_type\n",
    {
        "std_msgs/Header": _HEADER,
        "builtin_interfaces/Time": _TIME,
        "sensor_msgs/NavSatStatus": _NAVSAT_STATUS,
    },
)
ODOMETRY_DEF = _concat(
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n",
    {
        "std_msgs/Header": _HEADER,
        "builtin_interfaces/Time": _TIME,
        "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
        "geometry_msgs/Pose": _POSE,
        "geometry_msgs/Point": _VECTOR3,
        "geometry_msgs/Quaternion": _QUATERNION,
        "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
        "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
        "geometry_msgs/Vector3": _VECTOR3,
    },
)
CAMERA_INFO_DEF = _concat(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
    "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
    "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    {
        "std_msgs/Header": _HEADER,
        "builtin_interfaces/Time": _TIME,
        "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\n"
        "uint32 width\nbool do_rectify\n",
    },
)

IMAGE_DEF = _concat(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
    {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME},
)
_POSE_DEPS = {
    "std_msgs/Header": _HEADER,
    "builtin_interfaces/Time": _TIME,
    "geometry_msgs/Pose": _POSE,
    "geometry_msgs/Point": _VECTOR3,
    "geometry_msgs/Quaternion": _QUATERNION,
}
POSE_STAMPED_DEF = _concat("std_msgs/Header header\ngeometry_msgs/Pose pose\n", _POSE_DEPS)
POSE_WITH_COVARIANCE_STAMPED_DEF = _concat(
    "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n",
    {
        **_POSE_DEPS,
        "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    },
)
TF_MESSAGE_DEF = _concat(
    "geometry_msgs/TransformStamped[] transforms\n",
    {
        "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/Transform transform\n",
        "std_msgs/Header": _HEADER,
        "builtin_interfaces/Time": _TIME,
        "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\n"
        "geometry_msgs/Quaternion rotation\n",
        "geometry_msgs/Vector3": _VECTOR3,
        "geometry_msgs/Quaternion": _QUATERNION,
    },
)

POSE_ARRAY_DEF = _concat("std_msgs/Header header\ngeometry_msgs/Pose[] poses\n", _POSE_DEPS)
OCCUPANCY_GRID_DEF = _concat(
    "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n",
    {
        "std_msgs/Header": _HEADER,
        "builtin_interfaces/Time": _TIME,
        "nav_msgs/MapMetaData": "builtin_interfaces/Time map_load_time\nfloat32 resolution\n"
        "uint32 width\nuint32 height\ngeometry_msgs/Pose origin\n",
        "geometry_msgs/Pose": _POSE,
        "geometry_msgs/Point": _VECTOR3,
        "geometry_msgs/Quaternion": _QUATERNION,
    },
)
STRING_DEF = "string data\n"

_POSES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
ROS2_SCHEMAS: dict[str, tuple[str, ...]] = {
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "calibration": ("sensor_msgs/msg/CameraInfo",),
    "gps": ("sensor_msgs/msg/NavSatFix",),
    "odom": (*_POSES, "tf2_msgs/msg/TFMessage"),
    "ground_truth": _POSES,
}
MESSAGE_DEFINITIONS = {
    "sensor_msgs/msg/CompressedImage": COMPRESSED_IMAGE_DEF,
    "sensor_msgs/msg/Image": IMAGE_DEF,
    "sensor_msgs/msg/CameraInfo": CAMERA_INFO_DEF,
    "sensor_msgs/msg/NavSatFix": NAVSATFIX_DEF,
    "nav_msgs/msg/Odometry": ODOMETRY_DEF,
    "geometry_msgs/msg/PoseStamped": POSE_STAMPED_DEF,
    "geometry_msgs/msg/PoseWithCovarianceStamped": POSE_WITH_COVARIANCE_STAMPED_DEF,
    "tf2_msgs/msg/TFMessage": TF_MESSAGE_DEF,
    "geometry_msgs/msg/PoseArray": POSE_ARRAY_DEF,
    "nav_msgs/msg/OccupancyGrid": OCCUPANCY_GRID_DEF,
    "std_msgs/msg/String": STRING_DEF,
}
STATUS_NO_FIX = -1
ODOM_FRAME = "odom"  # the parent frame of the odometry transform in /tf (REP 105)
BASE_FRAMES = ("base_link", "base_footprint")  # its child, the first present


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pose_of(schema: str, m: Any) -> Any:
    """The geometry_msgs/Pose inside a pose-carrying message."""
    return m.pose if schema == "geometry_msgs/msg/PoseStamped" else m.pose.pose


def _pose2(t: int, frame_id: str, pose: Any) -> msgs.PoseMsg:
    p, o = pose.position, pose.orientation
    yaw = msgs.quaternion_to_yaw(o.x, o.y, o.z, o.w)
    return msgs.PoseMsg(t, str(frame_id), np.array([p.x, p.y, yaw], np.float64))


def _to_neutral(role: str, schema: str, m: Any) -> Decoded:
    """The neutral records of one decoded message (a /tf message holds 0 or 1 odometry
    transform)."""
    if schema == "tf2_msgs/msg/TFMessage":
        for base in BASE_FRAMES:  # in order of preference
            tr = next((tr for tr in m.transforms if tr.header.frame_id == ODOM_FRAME
                       and tr.child_frame_id == base), None)  # fmt: skip
            if tr is not None:
                tv, q = tr.transform.translation, tr.transform.rotation
                yaw = msgs.quaternion_to_yaw(q.x, q.y, q.z, q.w)
                pose = np.array([tv.x, tv.y, yaw], np.float64)
                return [msgs.PoseMsg(_stamp_ns(tr.header), ODOM_FRAME, pose)]
        return []
    t = _stamp_ns(m.header)
    if role == "image":
        if schema == "sensor_msgs/msg/Image":
            layout = msgs.RawLayout(
                int(m.width), int(m.height), str(m.encoding), int(m.step), bool(m.is_bigendian)
            )
            return [msgs.ImageMsg(t, "raw", bytes(m.data), layout)]
        return [msgs.ImageMsg(t, str(m.format), bytes(m.data))]
    if role == "calibration":
        k = np.array(m.k, np.float64).reshape(3, 3)
        return [
            msgs.CalibrationMsg(
                t, int(m.width), int(m.height), k, tuple(float(d) for d in m.d),
                m.distortion_model,
            )
        ]  # fmt: skip
    if role == "gps":
        cov = msgs.fix_covariance(m.position_covariance, int(m.position_covariance_type))
        if int(m.status.status) == STATUS_NO_FIX:
            return [msgs.FixMsg(t, float("nan"), float("nan"), float("nan"), cov)]
        return [msgs.FixMsg(t, float(m.latitude), float(m.longitude), float(m.altitude), cov)]
    return [_pose2(t, m.header.frame_id, _pose_of(schema, m))]


class Ros2Decoders:
    """Decoders of cdr bytes -> neutral records, one per (role, schema), built from the
    schema records of the log itself (so non-Humble but compatible definitions work)."""

    def __init__(self) -> None:
        self._factory = DecoderFactory()
        self._cache: dict[tuple[str, str, bytes], Callable[[bytes], Decoded]] = {}

    def decoder(self, role: str, schema: Schema) -> Callable[[bytes], Decoded]:
        key = (role, schema.name, bytes(schema.data))  # ids repeat across a bag's files
        fn = self._cache.get(key)
        if fn is None:
            # The schema text and the cdr bytes come from the file: the vendored rosidl
            # parser and the dynamic decoder raise many exception types on damaged input
            # (NameError, TypeError, InvalidSpecification, ...); all of them mean "bad data".
            try:
                raw = self._factory.decoder_for("cdr", schema)
            except Exception as e:
                raise ValueError(f"cannot parse the ros2msg schema {schema.name!r}: {e}") from e
            if raw is None:
                raise ValueError(f"schema {schema.name!r} is not a ros2msg schema")
            dec = raw

            def fn(data: bytes, _role: str = role) -> Decoded:
                try:
                    return _to_neutral(_role, schema.name, dec(data))
                except Exception as e:
                    raise ValueError(f"cannot decode a {schema.name} message: {e}") from e

            self._cache[key] = fn
        return fn
