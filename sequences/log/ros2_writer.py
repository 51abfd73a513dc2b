"""Write ROS 2 logs (profile ros2, cdr encoding, the standard message definitions of
``sequences.log.ros2``) with mcap-ros2-support: what ``ros2 bag play``, RViz and rosbags
read, atomically as every writer here (``sequences.log.writer.AtomicMcapWriter``).

``write(frame)`` writes the frame on the ROS 2 topics of the log schema
(``ROS2_TOPICS``): CompressedImage, CameraInfo (pinhole frames with K), NavSatFix (at the
fix's own timestamp, each once), odometry and ground truth as nav_msgs/Odometry in
"odom" and "map"; the ``rho_track.sequence`` metadata record goes first, so the log
reads back with ``sequences.open_log``. Result topics: ``write_pose``
(PoseWithCovarianceStamped), ``write_fix`` (NavSatFix), ``write_transforms`` (/tf or
/tf_static TFMessage), ``write_pose_array``, ``write_grid`` (OccupancyGrid),
``write_string``.

Poses are Pose2 ``(x_m, y_m, yaw_deg)`` in rho-track's convention; their covariance
``[3 x 3]`` over (x m, y m, yaw deg) becomes the 6 x 6 ROS covariance over (x, y, z,
roll, pitch, yaw) in m and rad, with z, roll and pitch unknown (variance 1e4, REP 145's
"large"), all zeros when the covariance is not known.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer
from numpy.typing import ArrayLike, NDArray

from rho_track.errors import LogError
from sequences.frame import Frame
from sequences.log.ros2 import MESSAGE_DEFINITIONS
from sequences.log.schema import (
    COVARIANCE_KNOWN,
    COVARIANCE_UNKNOWN,
    METADATA_NAME,
    known_covariance,
    yaw_to_quaternion,
)
from sequences.log.writer import AtomicMcapWriter

UNKNOWN_VARIANCE = 1e4  # z, roll, pitch: not estimated


def stamp(t: int) -> dict[str, int]:
    return {"sec": int(t) // 1_000_000_000, "nanosec": int(t) % 1_000_000_000}


def header(t: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": stamp(t), "frame_id": frame_id}


def pose_dict(pose: ArrayLike, z: float = 0.0) -> dict[str, Any]:
    x, y, yaw = (float(v) for v in np.asarray(pose, np.float64).reshape(3))
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    return {
        "position": {"x": x, "y": y, "z": float(z)},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def ros_covariance(cov3: ArrayLike | None) -> list[float]:
    """A Pose2 covariance ``[3 x 3]`` (m, m, deg) -> the row-major 6 x 6 ROS covariance
    (m, rad); zeros when None or the position part is not finite; a NaN yaw variance is
    unknown (1e4) and NaN cross terms 0."""
    if cov3 is None:
        return [0.0] * 36
    c = np.asarray(cov3, np.float64).reshape(3, 3).copy()
    if not np.all(np.isfinite(c[:2, :2])):
        return [0.0] * 36
    yaw_unknown = not np.isfinite(c[2, 2])
    c[~np.isfinite(c)] = 0.0
    scale = np.array([1.0, 1.0, math.pi / 180.0])
    c = c * np.outer(scale, scale)
    out = np.zeros((6, 6))
    idx = [0, 1, 5]
    out[np.ix_(idx, idx)] = c
    for i in (2, 3, 4, 5) if yaw_unknown else (2, 3, 4):
        out[i, i] = UNKNOWN_VARIANCE
    return out.reshape(36).tolist()


class Ros2LogWriter(AtomicMcapWriter):
    """Context manager writing Frames and result topics to a ROS 2 MCAP log."""

    FAMILY = "ros2"

    def _make(self, f: Any) -> None:
        self._schemas: dict[str, Any] = {}
        self._writer = Ros2Writer(
            f, chunk_size=self._chunk_size, compression=CompressionType.ZSTD, enable_crcs=True
        )
        self._writer.add_metadata(METADATA_NAME, self._record)

    def _finish(self) -> None:
        self._writer.finish()

    def write_message(self, topic: str, msgtype: str, message: dict[str, Any], t: int) -> None:
        """Any message of a type in ``MESSAGE_DEFINITIONS`` (as a dict), log_time =
        publish_time = ``t``."""
        t = self._check_time(topic, t)
        schema = self._schemas.get(msgtype)
        if schema is None:
            schema = self._writer.register_msgdef(msgtype, MESSAGE_DEFINITIONS[msgtype])
            self._schemas[msgtype] = schema
        try:
            self._writer.write_message(topic, schema, message, log_time=t, publish_time=t)
        except Exception as e:  # the cdr encoder raises many types on a bad value
            raise LogError(f"{self.path}: {topic}: cannot encode a {msgtype} ({e})") from None

    # ------------------------------------------------------------ results

    def write_pose(
        self,
        topic: str,
        t: int,
        pose: ArrayLike,
        frame_id: str = "map",
        covariance: ArrayLike | None = None,
    ) -> None:
        """A Pose2 as geometry_msgs/PoseWithCovarianceStamped (see the module docstring)."""
        p = self._require_finite(topic, t, pose, "pose")
        msg = {
            "header": header(t, frame_id),
            "pose": {"pose": pose_dict(p), "covariance": ros_covariance(covariance)},
        }
        self.write_message(topic, "geometry_msgs/msg/PoseWithCovarianceStamped", msg, t)

    def write_fix(
        self,
        topic: str,
        t: int,
        lat: float,
        lon: float,
        alt: float = 0.0,
        covariance_enu: ArrayLike | None = None,
        frame_id: str = "gps",
    ) -> None:
        """sensor_msgs/NavSatFix (covariance ENU m^2; None or not finite: UNKNOWN)."""
        self._require_finite(topic, t, (lat, lon), "coordinates")
        cov = known_covariance(covariance_enu)
        msg = {
            "header": header(t, frame_id),
            "status": {"status": 0, "service": 1},
            "latitude": float(lat),
            "longitude": float(lon),
            "altitude": float(alt),
            "position_covariance": [0.0] * 9 if cov is None else cov.tolist(),
            "position_covariance_type": COVARIANCE_UNKNOWN if cov is None else COVARIANCE_KNOWN,
        }
        self.write_message(topic, "sensor_msgs/msg/NavSatFix", msg, t)

    def write_transforms(
        self,
        t: int,
        transforms: Sequence[tuple[str, str, ArrayLike, float]],
        static: bool = False,
    ) -> None:
        """(parent, child, Pose2 of the child in the parent, z) as one TFMessage on /tf
        (or /tf_static)."""
        items = []
        for parent, child, pose, z in transforms:
            p = pose_dict(pose, z)
            items.append({
                "header": header(t, parent),
                "child_frame_id": child,
                "transform": {"translation": p["position"], "rotation": p["orientation"]},
            })  # fmt: skip
        topic = "/tf_static" if static else "/tf"
        self.write_message(topic, "tf2_msgs/msg/TFMessage", {"transforms": items}, t)

    def write_pose_array(self, topic: str, t: int, poses: ArrayLike, frame_id: str) -> None:
        arr = np.asarray(poses, np.float64).reshape(-1, 3)
        msg = {"header": header(t, frame_id), "poses": [pose_dict(p) for p in arr]}
        self.write_message(topic, "geometry_msgs/msg/PoseArray", msg, t)

    def write_grid(
        self,
        topic: str,
        t: int,
        values: NDArray[np.floating[Any]],
        resolution_m: float,
        origin_xy: tuple[float, float],
        frame_id: str = "map",
    ) -> None:
        """``values [H x W]`` in [0, 1], row 0 at the north edge (raster order), as a
        nav_msgs/OccupancyGrid (0..100; its row 0 is the south edge, ``origin_xy`` the
        world position of that row's first cell's corner)."""
        v = np.clip(np.asarray(values, np.float64), 0.0, 1.0)[::-1]
        h, w = v.shape
        data = np.round(100.0 * v).astype(np.int8).reshape(-1)
        msg = {
            "header": header(t, frame_id),
            "info": {
                "map_load_time": stamp(t),
                "resolution": float(resolution_m),
                "width": int(w),
                "height": int(h),
                "origin": pose_dict((origin_xy[0], origin_xy[1], 90.0)),  # yaw 90: ENU x
            },
            "data": data.tolist(),
        }
        self.write_message(topic, "nav_msgs/msg/OccupancyGrid", msg, t)

    def write_string(self, topic: str, t: int, text: str) -> None:
        self.write_message(topic, "std_msgs/msg/String", {"data": text}, t)

    # ------------------------------------------------------------ frames

    def _write_frame(self, frame: Frame, t: int, data: bytes, fmt: str, new_fix: bool) -> None:
        tp = self.topics
        cam = frame.camera
        if cam.model == "pinhole" and cam.K is not None:
            p = np.zeros((3, 4))
            p[:, :3] = cam.K
            info = {
                "header": header(t, "camera"),
                "height": cam.height,
                "width": cam.width,
                "distortion_model": "plumb_bob",
                "d": [float(d) for d in cam.D],
                "k": np.asarray(cam.K, np.float64).reshape(9).tolist(),
                "r": np.eye(3).reshape(9).tolist(),
                "p": p.reshape(12).tolist(),
                "binning_x": 0,
                "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                        "do_rectify": False},
            }  # fmt: skip
            self.write_message(tp.calibration, "sensor_msgs/msg/CameraInfo", info, t)
        g = frame.gps
        if g is not None and new_fix:
            self.write_fix(tp.gps, g.timestamp_ns, g.lat, g.lon, g.alt, g.covariance_enu)
        for topic, pose, fid in ((tp.odom, frame.odom, "odom"), (tp.ground_truth,
                                 frame.ground_truth, "map")):  # fmt: skip
            if pose is not None:
                odo = {
                    "header": header(t, fid),
                    "child_frame_id": "base_link",
                    "pose": {"pose": pose_dict(pose), "covariance": [0.0] * 36},
                    "twist": {
                        "twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                                  "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                        "covariance": [0.0] * 36,
                    },
                }  # fmt: skip
                self.write_message(topic, "nav_msgs/msg/Odometry", odo, t)
        img = {"header": header(t, "camera"), "format": fmt, "data": data}
        self.write_message(tp.image, "sensor_msgs/msg/CompressedImage", img, t)
