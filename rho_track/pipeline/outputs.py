"""Where ``localize`` writes its result: the input frames copied through and, per frame,
each track's pose and fix, the filter's particles and likelihood, and one summary record;
in one of two formats (``--output-format``):

| | foxglove (default) | ros2 |
|---|---|---|
| encoding | protobuf, Foxglove schemas | cdr, ROS 2 Humble messages |
| input topics | /camera/image, /gps, /odom, ... | /camera/image/compressed, /gps/fix, /odom, ... |
| /rho/pose/<track> | foxglove.PoseInFrame | geometry_msgs/PoseWithCovarianceStamped |
| /rho/fix/<track> | foxglove.LocationFix | sensor_msgs/NavSatFix |
| /rho/particles | foxglove.PosesInFrame | geometry_msgs/PoseArray |
| /rho/likelihood | foxglove.RawImage + origin pose | nav_msgs/OccupancyGrid |
| /rho/log | foxglove.Log (JSON) | std_msgs/String (JSON) |
| /tf | - | map -> odom -> base_link; /tf_static base_link -> camera, gps |

The ROS 2 transform tree follows REP 105: ``odom -> base_link`` is the frame's odometry
(the filtered pose when the log has none), ``map -> odom`` the filtered pose composed with
the inverse of that odometry, so ``map -> base_link`` is the filter's estimate at every
frame it has one; ``base_link -> camera`` (the camera height when the log's metadata
gives it) and ``base_link -> gps`` (the antenna, where the fixes are) are static. Both
formats read back with ``sequences.open_log`` and ``report``.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Protocol

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log
from numpy.typing import NDArray

from rho_track.errors import ConfigError
from rho_track.geo import LocalFrame, between, compose
from rho_track.osm.raster import RasterGrid
from rho_track.pipeline.keys import (
    LIKELIHOOD_ORIGIN_TOPIC,
    LIKELIHOOD_TOPIC,
    LOG_TOPIC,
    PARTICLES_TOPIC,
    fix_topic,
    pose_topic,
)
from sequences import Frame, LogWriter, SequenceMeta
from sequences.log.ros2_writer import Ros2LogWriter
from sequences.log.schema import poses_in_frame_msg, raw_image_msg, timestamp_msg

F64 = NDArray[np.float64]
OUTPUT_FORMATS = ("foxglove", "ros2")
_ALT_VAR = 1e4  # m^2: altitude is not estimated
# The identity transform as a Pose2: a frame whose x axis is its parent's (compass 90, east)
IDENTITY = np.array([0.0, 0.0, 90.0])


def _enu_cov(cov2: F64 | None) -> F64 | None:
    if cov2 is None:
        return None
    c = np.zeros((3, 3))
    c[:2, :2] = cov2
    c[2, 2] = _ALT_VAR
    return c


class ResultWriter(Protocol):
    """What ``localize`` writes a result through (a context manager: atomic)."""

    def __enter__(self) -> ResultWriter: ...
    def __exit__(self, *exc: Any) -> None: ...
    def write_frame(self, frame: Frame) -> None: ...
    def write_track(self, track: str, t: int, pose: F64, cov: F64 | None) -> None: ...
    def write_particles(self, t: int, poses: F64) -> None: ...
    def write_likelihood(self, t: int, marginal: F64, grid: RasterGrid) -> None: ...
    def write_summary(self, t: int, summary: dict[str, Any]) -> None: ...


class _Base:
    """Pose + fix per track (the fix in WGS84 through the log's origin)."""

    def __init__(self, writer: Any, enu: LocalFrame) -> None:
        self.w = writer
        self.enu = enu

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.w.__exit__(*exc)

    def _fix(self, track: str, t: int, pose: F64, cov2: F64 | None) -> None:
        lat, lon, _ = self.enu.from_enu(pose[0], pose[1], 0.0)
        self.w.write_fix(fix_topic(track), t, float(lat), float(lon), 0.0, _enu_cov(cov2))

    def write_frame(self, frame: Frame) -> None:
        self.w.write(frame, image_bytes=frame.extra.get("image_bytes"),
                     image_format=frame.extra.get("image_format"))  # fmt: skip


class FoxgloveResult(_Base):
    def write_track(self, track: str, t: int, pose: F64, cov: F64 | None) -> None:
        self.w.write_pose(pose_topic(track), t, pose, "map")
        self._fix(track, t, pose, None if cov is None else cov[:2, :2])

    def write_particles(self, t: int, poses: F64) -> None:
        self.w.write_message(PARTICLES_TOPIC, poses_in_frame_msg(t, poses, "map"), t)

    def write_likelihood(self, t: int, marginal: F64, grid: RasterGrid) -> None:
        img = np.round(255.0 * marginal / marginal.max()).astype(np.uint8)
        self.w.write_message(LIKELIHOOD_TOPIC, raw_image_msg(t, img, "mono8"), t)
        self.w.write_pose(LIKELIHOOD_ORIGIN_TOPIC, t, np.array([grid.x0, grid.y0, 0.0]), "map")

    def write_summary(self, t: int, summary: dict[str, Any]) -> None:
        msg = Log(timestamp=timestamp_msg(t), level=Log.INFO, message=json.dumps(summary),
                  name="rho-track localize")  # fmt: skip
        self.w.write_message(LOG_TOPIC, msg, t)


class Ros2Result(_Base):
    def __init__(self, writer: Ros2LogWriter, enu: LocalFrame, meta: SequenceMeta) -> None:
        super().__init__(writer, enu)
        h = meta.camera_height_m
        self._camera_z = float(h) if math.isfinite(h) else 0.0
        self._odom: dict[int, F64] = {}  # frame time -> its odometry pose (this frame only)
        self._static_done = False

    def write_frame(self, frame: Frame) -> None:
        super().write_frame(frame)
        t = frame.timestamp_ns
        if not self._static_done:
            static = [("base_link", "camera", IDENTITY, self._camera_z),
                      ("base_link", "gps", IDENTITY, 0.0)]  # fmt: skip
            self.w.write_transforms(t, static, static=True)
            self._static_done = True
        self._odom = {}
        if frame.odom is not None and np.all(np.isfinite(frame.odom)):
            self._odom[t] = np.asarray(frame.odom, np.float64)

    def write_track(self, track: str, t: int, pose: F64, cov: F64 | None) -> None:
        self.w.write_pose(pose_topic(track), t, pose, "map", cov)
        self._fix(track, t, pose, None if cov is None else cov[:2, :2])
        if track != "filtered":
            return
        odom = self._odom.get(t)
        if odom is None:  # no odometry: odom coincides with map, base_link is the estimate
            tfs = [("map", "odom", IDENTITY, 0.0), ("odom", "base_link", pose, 0.0)]
        else:
            # the odom frame's pose in map: map_T_base * inverse(odom_T_base)
            map_to_odom = compose(pose, between(odom, IDENTITY))
            tfs = [("map", "odom", map_to_odom, 0.0), ("odom", "base_link", odom, 0.0)]
        self.w.write_transforms(t, tfs)

    def write_particles(self, t: int, poses: F64) -> None:
        self.w.write_pose_array(PARTICLES_TOPIC, t, poses, "map")

    def write_likelihood(self, t: int, marginal: F64, grid: RasterGrid) -> None:
        r = grid.resolution
        h = marginal.shape[0]
        # cell (0, 0) of the grid is centred at (x0, y0), the raster's north-west cell
        origin = (grid.x0 - 0.5 * r, grid.y0 - (h - 0.5) * r)
        self.w.write_grid(LIKELIHOOD_TOPIC, t, marginal / marginal.max(), r, origin)

    def write_summary(self, t: int, summary: dict[str, Any]) -> None:
        self.w.write_string(LOG_TOPIC, t, json.dumps(summary))


def open_result(
    fmt: str, path: str | os.PathLike[str], meta: SequenceMeta, enu: LocalFrame
) -> FoxgloveResult | Ros2Result:
    """The result writer of ``fmt`` (``OUTPUT_FORMATS``) at ``path``."""
    if fmt == "foxglove":
        return FoxgloveResult(LogWriter(path, meta), enu)
    if fmt == "ros2":
        return Ros2Result(Ros2LogWriter(path, meta), enu, meta)
    raise ConfigError(f"output format {fmt!r} not in {', '.join(OUTPUT_FORMATS)}")
