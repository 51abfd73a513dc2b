"""ROS 2 input (profile ros2, cdr encoding) without ROS installed, through mcap-ros2-support.

Roles and their message types:

| role | type |
|---|---|
| image | sensor_msgs/msg/CompressedImage |
| calibration | sensor_msgs/msg/CameraInfo (optional) |
| gps | sensor_msgs/msg/NavSatFix (a fix with status STATUS_NO_FIX is no fix) |
| odom | nav_msgs/msg/Odometry (pose.pose, drifting "odom" frame) |
| ground_truth | nav_msgs/msg/Odometry (pose.pose in the ENU "map" frame; optional) |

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

from sequences.log.schema import (
    AuxMsg,
    CalibrationMsg,
    FixMsg,
    ImageMsg,
    PoseMsg,
    quaternion_to_yaw,
)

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

ROS2_SCHEMAS = {
    "image": "sensor_msgs/msg/CompressedImage",
    "calibration": "sensor_msgs/msg/CameraInfo",
    "gps": "sensor_msgs/msg/NavSatFix",
    "odom": "nav_msgs/msg/Odometry",
    "ground_truth": "nav_msgs/msg/Odometry",
}
MESSAGE_DEFINITIONS = {
    "sensor_msgs/msg/CompressedImage": COMPRESSED_IMAGE_DEF,
    "sensor_msgs/msg/CameraInfo": CAMERA_INFO_DEF,
    "sensor_msgs/msg/NavSatFix": NAVSATFIX_DEF,
    "nav_msgs/msg/Odometry": ODOMETRY_DEF,
}
STATUS_NO_FIX = -1


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _to_neutral(role: str, m: Any) -> ImageMsg | AuxMsg:
    t = _stamp_ns(m.header)
    if role == "image":
        return ImageMsg(t, str(m.format), bytes(m.data))
    if role == "calibration":
        k = np.array(m.k, np.float64).reshape(3, 3)
        return CalibrationMsg(
            t, int(m.width), int(m.height), k, tuple(float(d) for d in m.d), m.distortion_model
        )
    if role == "gps":
        cov = np.array(m.position_covariance, np.float64).reshape(3, 3)
        if int(m.status.status) == STATUS_NO_FIX:
            return FixMsg(t, float("nan"), float("nan"), float("nan"), cov)
        return FixMsg(t, float(m.latitude), float(m.longitude), float(m.altitude), cov)
    p, o = m.pose.pose.position, m.pose.pose.orientation
    yaw = quaternion_to_yaw(o.x, o.y, o.z, o.w)
    return PoseMsg(t, str(m.header.frame_id), np.array([p.x, p.y, yaw], np.float64))


class Ros2Decoders:
    """Decoders of cdr bytes -> neutral records, one per (role, schema), built from the
    schema records of the log itself (so non-Humble but compatible definitions work)."""

    def __init__(self) -> None:
        self._factory = DecoderFactory()
        self._cache: dict[tuple[str, int], Callable[[bytes], Any]] = {}

    def decoder(self, role: str, schema: Schema) -> Callable[[bytes], ImageMsg | AuxMsg]:
        key = (role, schema.id)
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

            def fn(data: bytes, _role: str = role) -> ImageMsg | AuxMsg:
                try:
                    return _to_neutral(_role, dec(data))
                except Exception as e:
                    raise ValueError(f"cannot decode a {schema.name} message: {e}") from e

            self._cache[key] = fn
        return fn
