"""Where ``localize`` writes its result: the input frames copied through and, per frame,
each track's pose and fix, the transform tree, the filter's particles and likelihood, the
map, and one summary record; in one of two formats (``--output-format``):

| | foxglove (default) | ros2 |
|---|---|---|
| encoding | protobuf, Foxglove schemas | cdr, ROS 2 Humble messages |
| input topics | /camera/image, /gps, /odom, ... | /camera/image/compressed, /gps/fix, /odom, ... |
| /rho/pose/<track> | foxglove.PoseInFrame | geometry_msgs/PoseWithCovarianceStamped |
| /rho/fix/<track> | foxglove.LocationFix (ENU covariance) | sensor_msgs/NavSatFix |
| /rho/particles | foxglove.PosesInFrame | geometry_msgs/PoseArray |
| /rho/likelihood | foxglove.Grid (float32 ``likelihood``) | nav_msgs/OccupancyGrid |
| /rho/map | foxglove.Grid (``red, green, blue, alpha``) | - |
| /rho/log | foxglove.Log (JSON) | std_msgs/String (JSON) |
| /tf | foxglove.FrameTransforms | tf2_msgs/TFMessage (+ /tf_static) |

The transform tree follows REP 105 in both: ``odom -> base_link`` is the frame's odometry
(the filtered pose when the log has none), ``map -> odom`` the filtered pose composed with
the inverse of that odometry, so ``map -> base_link`` is the filter's estimate at every
frame it has one; ``base_link -> camera`` (the camera height when the log's metadata
gives it) and ``base_link -> gps`` (the antenna, where the fixes are) are static (written
with the first frame). Every frame_id a message uses (map, odom, base_link, camera, gps)
is reachable from ``map``. Grids lie in the map frame's x-y plane (Grid rows run north,
so the message's first row is the raster's south row). ``/rho/map`` is written once, at
the first frame's time, when the log is done: the OSM raster (colourized, 0.5 m cells)
around everything the result shows plus a margin, so the 3D panel draws map and tracks
together; the Map panel has its own tiles and shows the fixes. Covariances: every track's
fix carries its position covariance where it has one (``localize``'s docstring). Both
formats read back with ``sequences.open_log`` and ``report``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log
from numpy.typing import NDArray

from rho_track.errors import ConfigError
from rho_track.geo import LocalFrame, between, compose
from rho_track.osm.map import OsmMap
from rho_track.osm.raster import RasterGrid
from rho_track.osm.render import colourize
from rho_track.pipeline.keys import (
    LIKELIHOOD_TOPIC,
    LOG_TOPIC,
    MAP_TOPIC,
    PARTICLES_TOPIC,
    STATE_TOPIC,
    TF_TOPIC,
    fix_topic,
    pose_topic,
)
from sequences import Frame, LogWriter, SequenceMeta
from sequences.log.foxglove import grid_msg, poses_in_frame_msg, timestamp_msg
from sequences.log.ros2_writer import Ros2LogWriter

F64 = NDArray[np.float64]
OUTPUT_FORMATS = ("foxglove", "ros2")
_ALT_VAR = 1e4  # m^2: altitude is not estimated
# The identity transform as a Pose2: a frame whose x axis is its parent's (compass 90, east)
IDENTITY = np.array([0.0, 0.0, 90.0])
MAP_MARGIN_M = 60.0  # /rho/map: around the tracks and fixes
MAP_MAX_CELLS = 2048  # /rho/map: cells per side at most (a coarser grid beyond)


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
    def write_state(self, t: int, state: str) -> None: ...
    def write_map(self, osm_map: OsmMap) -> None: ...


@dataclass
class FrameOutputs:
    """What ``localize`` writes for one frame besides its input topics (kept by the resume
    checkpoint, so a resumed run writes the frames before it again)."""

    odom: F64 | None = None  # the odometry the filter used (VO's, when computed)
    odom_replaced: bool = False  # whether ``odom`` replaced the log's
    tracks: list[tuple[str, F64, F64 | None]] = field(default_factory=list)
    particles: F64 | None = None
    likelihood: tuple[F64, RasterGrid] | None = None
    state: str | None = None  # searching | localized

    def write(self, w: ResultWriter, t: int) -> None:
        """Every track's pose and fix, the particles and the likelihood, at time ``t``."""
        for track, pose, cov in self.tracks:
            w.write_track(track, t, pose, cov)
        if self.particles is not None:
            w.write_particles(t, self.particles)
        if self.likelihood is not None:
            w.write_likelihood(t, *self.likelihood)
        if self.state is not None:
            w.write_state(t, self.state)


class _Base:
    """Pose + fix per track (the fix in WGS84 through the log's origin), the transform
    tree (module docstring), the extent of what was written (for the map)."""

    def __init__(self, writer: Any, enu: LocalFrame, meta: SequenceMeta) -> None:
        self.w = writer
        self.enu = enu
        h = meta.camera_height_m
        self._camera_z = float(h) if math.isfinite(h) else 0.0
        self._odom: F64 | None = None  # the current frame's odometry pose
        self._t0: int | None = None  # the first frame's time
        self._lo = np.full(2, np.inf)  # extent of the positions written (ENU m)
        self._hi = np.full(2, -np.inf)

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.w.__exit__(*exc)

    def _extend(self, xy: Any) -> None:
        p = np.asarray(xy, np.float64)[:2]
        if np.all(np.isfinite(p)):
            self._lo, self._hi = np.minimum(self._lo, p), np.maximum(self._hi, p)

    def _fix(self, track: str, t: int, pose: F64, cov2: F64 | None) -> None:
        lat, lon, _ = self.enu.from_enu(pose[0], pose[1], 0.0)
        self.w.write_fix(fix_topic(track), t, float(lat), float(lon), 0.0, _enu_cov(cov2))

    def _write_transforms(self, t: int, tfs: list[tuple[str, str, F64, float]],
                          static: bool) -> None:  # fmt: skip
        raise NotImplementedError

    def write_frame(self, frame: Frame) -> None:
        self.w.write(frame, image_bytes=frame.extra.get("image_bytes"),
                     image_format=frame.extra.get("image_format"))  # fmt: skip
        t = frame.timestamp_ns
        if self._t0 is None:
            self._t0 = t
            static = [("base_link", "camera", IDENTITY, self._camera_z),
                      ("base_link", "gps", IDENTITY, 0.0)]  # fmt: skip
            self._write_transforms(t, static, True)
        self._odom = None
        if frame.odom is not None and np.all(np.isfinite(frame.odom)):
            self._odom = np.asarray(frame.odom, np.float64)
        if frame.gps is not None:
            self._extend(frame.gps.xy)

    def write_track(self, track: str, t: int, pose: F64, cov: F64 | None) -> None:
        self._write_pose(track, t, pose, cov)
        self._fix(track, t, pose, None if cov is None else cov[:2, :2])
        self._extend(pose)
        if track != "filtered":
            return
        if self._odom is None:  # no odometry: odom coincides with map, base_link the estimate
            tfs = [("map", "odom", IDENTITY, 0.0), ("odom", "base_link", pose, 0.0)]
        else:
            # the odom frame's pose in map: map_T_base * inverse(odom_T_base)
            map_to_odom = compose(pose, between(self._odom, IDENTITY))
            tfs = [("map", "odom", map_to_odom, 0.0), ("odom", "base_link", self._odom, 0.0)]
        self._write_transforms(t, tfs, False)

    def _write_pose(self, track: str, t: int, pose: F64, cov: F64 | None) -> None:
        raise NotImplementedError

    def write_map(self, osm_map: OsmMap) -> None:
        """Nothing by default (ROS 2: no colour grid message)."""


class FoxgloveResult(_Base):
    def _write_pose(self, track: str, t: int, pose: F64, cov: F64 | None) -> None:
        self.w.write_pose(pose_topic(track), t, pose, "map")

    def _write_transforms(self, t: int, tfs: list[tuple[str, str, F64, float]],
                          static: bool) -> None:  # fmt: skip
        self.w.write_transforms(t, tfs, TF_TOPIC)

    def write_particles(self, t: int, poses: F64) -> None:
        self.w.write_message(PARTICLES_TOPIC, poses_in_frame_msg(t, poses, "map"), t)

    def write_likelihood(self, t: int, marginal: F64, grid: RasterGrid) -> None:
        v = (marginal / marginal.max()).astype(np.float32)
        r = grid.resolution
        corner = (grid.x0 - 0.5 * r, grid.y0 - (v.shape[0] - 0.5) * r)
        self.w.write_message(LIKELIHOOD_TOPIC, grid_msg(t, v, ["likelihood"], r, corner), t)

    def write_map(self, osm_map: OsmMap) -> None:
        """/rho/map: the colourized raster around the extent written, at the first
        frame's time."""
        if self._t0 is None or not np.all(np.isfinite(self._lo)):
            return
        g = osm_map.grid
        lo, hi = self._lo - MAP_MARGIN_M, self._hi + MAP_MARGIN_M
        u0, v0 = np.floor(g.world_to_pixel((lo[0], hi[1]))).astype(int)
        u1, v1 = np.ceil(g.world_to_pixel((hi[0], lo[1]))).astype(int) + 1
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, g.width), min(v1, g.height)
        if u1 <= u0 or v1 <= v0:
            return
        step = max(1, math.ceil(max(u1 - u0, v1 - v0) / MAP_MAX_CELLS))  # long drives: coarser
        crop = osm_map.canvas[:, v0:v1:step, u0:u1:step]
        rgb = colourize(np.ascontiguousarray(crop), node_radius=0)
        rgba = np.concatenate([rgb, np.full((*rgb.shape[:2], 1), 255, np.uint8)], axis=2)
        r = g.resolution
        corner = (g.x0 + (u0 - 0.5) * r, g.y0 - (v0 + rgba.shape[0] * step - 0.5) * r)
        rgba_fields = ["red", "green", "blue", "alpha"]
        msg = grid_msg(self._t0, rgba, rgba_fields, r * step, corner)
        self.w.write_message(MAP_TOPIC, msg, self._t0)

    def write_summary(self, t: int, summary: dict[str, Any]) -> None:
        msg = Log(timestamp=timestamp_msg(t), level=Log.INFO, message=json.dumps(summary),
                  name="rho-track localize")  # fmt: skip
        self.w.write_message(LOG_TOPIC, msg, t)

    def write_state(self, t: int, state: str) -> None:
        msg = Log(timestamp=timestamp_msg(t), level=Log.INFO, message=state,
                  name="rho-track state")  # fmt: skip
        self.w.write_message(STATE_TOPIC, msg, t)


class Ros2Result(_Base):
    def _write_pose(self, track: str, t: int, pose: F64, cov: F64 | None) -> None:
        self.w.write_pose(pose_topic(track), t, pose, "map", cov)

    def _write_transforms(self, t: int, tfs: list[tuple[str, str, F64, float]],
                          static: bool) -> None:  # fmt: skip
        self.w.write_transforms(t, tfs, static=static)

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

    def write_state(self, t: int, state: str) -> None:
        self.w.write_string(STATE_TOPIC, t, state)


def open_result(
    fmt: str, path: str | os.PathLike[str], meta: SequenceMeta, enu: LocalFrame
) -> FoxgloveResult | Ros2Result:
    """The result writer of ``fmt`` (``OUTPUT_FORMATS``) at ``path``."""
    if fmt == "foxglove":
        return FoxgloveResult(LogWriter(path, meta), enu, meta)
    if fmt == "ros2":
        return Ros2Result(Ros2LogWriter(path, meta), enu, meta)
    raise ConfigError(f"output format {fmt!r} not in {', '.join(OUTPUT_FORMATS)}")
