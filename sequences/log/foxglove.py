"""The Foxglove protobuf family of sequence logs, the counterpart of sequences.log.ros2:
builders of its messages, for the writer (sequences.log.writer) and for the output topics
(``/rho/pose/*``, ``/rho/fix/*``, ``/rho/particles``, ``/rho/likelihood``, ``/rho/map``,
``/tf``), and the decoder of its input messages to the neutral records of
sequences.log.schema. A Pose2 is a Pose whose orientation is the rotation about z of
:func:`~sequences.log.schema.yaw_to_quaternion`; timestamps are protobuf Timestamps.
"""

from __future__ import annotations

from collections.abc import Sequence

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

from sequences.log.schema import (
    AuxMsg,
    CalibrationMsg,
    FixMsg,
    ImageMsg,
    PoseMsg,
    RawLayout,
    fix_covariance,
    known_covariance,
    pose2_array,
    quaternion_to_yaw,
    yaw_to_quaternion,
)

# ---------------------------------------------------------------- builders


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


# ---------------------------------------------------------------- decoders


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
