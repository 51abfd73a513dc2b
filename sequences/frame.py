"""The records a sequence log holds (docs/ARCHITECTURE.md, Sequence logs), independent of how
it is stored.

Frames are what the localizer consumes: one image with the GPS fix, odometry pose and
(optional) ground-truth pose that belong to it. Poses are Pose2 in rho-track's convention
(rho_track.geo): ``(x_m, y_m, yaw_deg)``, compass yaw clockwise from north.

In MCAP, a Pose2 is a foxglove.PoseInFrame whose position is (x, y, z) in metres and whose
orientation is the rotation from the body frame (x forward, y left, z up; REP 103) to the
world frame, i.e. a rotation about z by the ENU angle ``theta = radians(90 - yaw_deg)``:
quaternion ``(0, 0, sin(theta / 2), cos(theta / 2))``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

CameraModel = Literal["equirectangular", "pinhole"]


@dataclass(frozen=True)
class CameraInfo:
    """How the image was formed. Panoramas: equirectangular, column 0 at yaw -180 deg
    relative to the camera heading, row 0 at +90 deg elevation. Pinhole: ``K`` 3x3 and
    OpenCV-order distortion ``D`` (empty for an undistorted image)."""

    model: CameraModel
    width: int
    height: int
    K: NDArray[np.float64] | None = None  # [3 x 3], pinhole only
    D: tuple[float, ...] = ()


@dataclass(frozen=True)
class GpsFix:
    """A GNSS fix: geodetic position, the same in the log's ENU frame, and its
    ENU covariance (m^2, row-major 3x3, east-north-up)."""

    timestamp_ns: int
    lat: float
    lon: float
    alt: float
    xy: tuple[float, float]  # ENU (x east, y north) metres in the log's frame
    covariance_enu: NDArray[np.float64]  # [3 x 3]


@dataclass(frozen=True)
class SequenceMeta:
    """The ``rho_track.sequence`` MCAP metadata record."""

    origin_lat: float
    origin_lon: float
    camera_model: CameraModel
    camera_height_m: float
    source: str  # synthetic | mapillary | ...
    name: str = ""
    extra: dict[str, str] = field(default_factory=dict)  # e.g. the noise model, JSON-encoded


@dataclass
class Frame:
    """One camera frame with the measurements that belong to it."""

    index: int
    timestamp_ns: int
    image: NDArray[np.uint8] | None  # [H x W x 3] RGB; None when read without decoding
    camera: CameraInfo
    gps: GpsFix | None
    odom: NDArray[np.float64] | None  # [3] Pose2 in the drifting "odom" frame
    ground_truth: NDArray[np.float64] | None = None  # [3] Pose2 in the "map" (ENU) frame
    extra: dict[str, Any] = field(default_factory=dict)
