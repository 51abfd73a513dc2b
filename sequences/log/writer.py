"""Write sequence logs: the Foxglove protobuf family, zstd chunks, ``log_time =
publish_time =`` the message's own timestamp, and the ``rho_track.sequence`` metadata record
(written first, so a log cut off mid-way still carries it).

Output is atomic: the log is written to a temporary file beside the final name and renamed
on a successful close; after an exception nothing exists under the final name.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

import cv2
import numpy as np
from mcap.well_known import MessageEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema
from numpy.typing import ArrayLike, NDArray

from rho_track.errors import LogError
from rho_track.io_utils import atomic_open
from sequences.frame import Frame, SequenceMeta
from sequences.log.foxglove import (
    camera_calibration_msg,
    compressed_image_msg,
    frame_transforms_msg,
    location_fix_msg,
    pose_in_frame_msg,
)
from sequences.log.schema import METADATA_NAME, Family, LogTopics, meta_to_record, resolve_topics

ImageFormat = Literal["jpeg", "png"]


def encode_image(image: np.ndarray, fmt: ImageFormat = "jpeg", jpeg_quality: int = 90) -> bytes:
    """RGB ``[H x W x 3]`` uint8 -> JPEG or PNG bytes."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected an RGB [H x W x 3] uint8 image, got {arr.dtype} {arr.shape}")
    bgr = np.ascontiguousarray(arr[:, :, ::-1])
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {arr.shape} image as {fmt}")
    return buf.tobytes()


class AtomicMcapWriter:
    """What every MCAP writer here shares: the file is written under a temporary name and
    renamed on a successful close (after an exception nothing exists under the final
    name), timestamps may not go back in time on a topic, and frames are written in time
    order with each GPS fix once. Subclasses make their MCAP writer in ``_make(f)``,
    finish it in ``_finish()`` and write a frame's messages in ``_write_frame``."""

    FAMILY: Family = "foxglove"  # the topic names (sequences.log.schema.DEFAULT_TOPICS)

    def __init__(
        self,
        path: str | os.PathLike[str],
        meta: SequenceMeta,
        *,
        topics: LogTopics | Mapping[str, str] | None = None,
        image_format: ImageFormat = "jpeg",
        jpeg_quality: int = 90,
        chunk_size: int = 1 << 20,
    ) -> None:
        self.path = Path(path)
        self.meta = meta
        self.topics = resolve_topics(self.FAMILY, topics)
        self._record = meta_to_record(meta)  # validates before anything is created
        self._chunk_size = chunk_size
        self.image_format: ImageFormat = image_format
        self.jpeg_quality = int(jpeg_quality)
        self.frames_written = 0
        self._last_t: int | None = None
        self._last_fix_t: int | None = None
        self._last_topic_t: dict[str, int] = {}
        self._stack = contextlib.ExitStack()
        try:
            f = self._stack.enter_context(atomic_open(self.path))
            self._make(f)
        except BaseException as e:
            self._stack.__exit__(type(e), e, e.__traceback__)
            raise
        self._open = True

    def _make(self, f: Any) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:
            self.abort(exc)

    def close(self) -> Path:
        """Finish the MCAP (summary, footer) and move it under its final name."""
        if self._open:
            self._open = False
            try:
                self._finish()
            except BaseException as e:
                self._stack.__exit__(type(e), e, e.__traceback__)
                raise
            self._stack.close()
        return self.path

    def abort(self, exc: BaseException | None = None) -> None:
        """Drop the temporary file; nothing appears under the final name."""
        if self._open:
            self._open = False
            err = exc if exc is not None else LogError(f"{self.path}: writing aborted")
            with contextlib.suppress(BaseException):
                self._stack.__exit__(type(err), err, err.__traceback__)

    def write(
        self, frame: Frame, *, image_bytes: bytes | None = None, image_format: str | None = None
    ) -> None:
        """Write one frame: its image (``image_bytes``, already JPEG/PNG, e.g. a Mapillary
        original or ``frame.extra["image_bytes"]`` of a frame read from a log, is copied as
        is instead of encoding ``frame.image``), calibration, GPS fix (at its own
        timestamp, each fix once), odometry and ground truth."""
        t = int(frame.timestamp_ns)
        if self._last_t is not None and t <= self._last_t:
            raise LogError(
                f"{self.path}: frame {frame.index}: timestamp {t} ns is not after the previous "
                f"frame's {self._last_t} ns"
            )
        if image_bytes is None:
            if frame.image is None:
                raise LogError(f"{self.path}: frame {frame.index} has neither image nor bytes")
            data = encode_image(frame.image, self.image_format, self.jpeg_quality)
            fmt: str = self.image_format
        else:
            data, fmt = image_bytes, image_format or "jpeg"
        g = frame.gps
        new_fix = g is not None and (self._last_fix_t is None or g.timestamp_ns > self._last_fix_t)
        self._write_frame(frame, t, data, fmt, new_fix)
        if new_fix:
            assert g is not None
            self._last_fix_t = g.timestamp_ns
        self._last_t = t
        self.frames_written += 1

    def _write_frame(self, frame: Frame, t: int, data: bytes, fmt: str, new_fix: bool) -> None:
        raise NotImplementedError

    def _require_finite(
        self, topic: str, timestamp_ns: int, values: ArrayLike, what: str
    ) -> NDArray[np.float64]:
        """``values`` as a float array; LogError when one is NaN or infinite."""
        v = np.asarray(values, np.float64).reshape(-1)
        if not np.all(np.isfinite(v)):
            raise LogError(f"{self.path}: {topic}: NaN or infinite {what} at {timestamp_ns} ns")
        return v

    def _check_time(self, topic: str, timestamp_ns: int) -> int:
        """``timestamp_ns`` as int after checking the writer is open and the topic's time
        does not go back (LogError)."""
        if not self._open:
            raise LogError(f"{self.path}: writer is closed")
        t = int(timestamp_ns)
        last = self._last_topic_t.get(topic)
        if t < 0 or (last is not None and t < last):
            raise LogError(f"{self.path}: {topic}: timestamp {t} ns goes back in time")
        self._last_topic_t[topic] = t
        return t


class ProtobufMcap:
    """Protobuf messages into an MCAP file with **one schema record per message type**
    (mcap-protobuf-support's Writer registers one per topic: a result with 15 PoseInFrame
    and LocationFix topics would carry 15 copies of 3 schemas) and one channel per topic."""

    def __init__(self, output: Any, chunk_size: int) -> None:
        self._writer = McapWriter(output, chunk_size=chunk_size,
                                  compression=CompressionType.ZSTD, enable_crcs=True)  # fmt: skip
        self._writer.start(profile="", library=f"{LIBRARY_IDENTIFIER} rho-track")
        self._schemas: dict[str, int] = {}  # message type -> schema id
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, type)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def write_message(self, topic: str, message: Any, log_time: int, publish_time: int) -> None:
        typename: str = type(message).DESCRIPTOR.full_name
        if topic in self._channels:
            channel_id, known = self._channels[topic]
            if typename != known:
                raise ValueError(f"topic '{topic}' has type {known}, cannot write a {typename}")
        else:
            if typename not in self._schemas:
                self._schemas[typename] = register_schema(self._writer, type(message))
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf,
                schema_id=self._schemas[typename],
            )  # fmt: skip
            self._channels[topic] = (channel_id, typename)
        data = message.SerializeToString()
        self._writer.add_message(channel_id, log_time, data, publish_time)

    def finish(self) -> None:
        self._writer.finish()


class LogWriter(AtomicMcapWriter):
    """Context manager writing Frames (and any extra Foxglove topics) to an MCAP log.

    ``write(frame)`` writes, all with the frame's timestamp: /camera/calibration (pinhole
    frames with K), /gps (at the fix's own timestamp, each fix once), /odom ("odom"),
    /ground_truth/pose ("map") when present, and /camera/image. ``write_message`` adds any
    other topic (e.g. ``/rho/pose/per_frame``), see also ``write_pose`` and ``write_fix``.
    """

    FAMILY = "foxglove"

    def _make(self, f: Any) -> None:
        self._writer = ProtobufMcap(f, self._chunk_size)
        self._writer.add_metadata(METADATA_NAME, self._record)

    def _finish(self) -> None:
        self._writer.finish()

    # ------------------------------------------------------------ messages

    def write_message(self, topic: str, message: Any, timestamp_ns: int) -> None:
        """Write any Foxglove protobuf message with log_time = publish_time = timestamp_ns.

        Timestamps must not decrease on a topic (LogError), so readers see time order.
        """
        t = self._check_time(topic, timestamp_ns)
        try:
            self._writer.write_message(topic, message, log_time=t, publish_time=t)
        except ValueError as e:  # a topic already registered with another schema
            raise LogError(f"{self.path}: {e}") from None

    def write_pose(
        self, topic: str, timestamp_ns: int, pose: ArrayLike, frame_id: str = "map"
    ) -> None:
        """A Pose2 ``[3] (x_m, y_m, yaw_deg)`` as foxglove.PoseInFrame."""
        p = self._require_finite(topic, timestamp_ns, pose, "pose")
        self.write_message(topic, pose_in_frame_msg(timestamp_ns, p, frame_id), timestamp_ns)

    def write_fix(
        self,
        topic: str,
        timestamp_ns: int,
        lat: float,
        lon: float,
        alt: float = 0.0,
        covariance_enu: ArrayLike | None = None,
    ) -> None:
        """A geodetic position as foxglove.LocationFix (covariance ENU, m^2)."""
        self._require_finite(topic, timestamp_ns, (lat, lon), "coordinates")
        msg = location_fix_msg(timestamp_ns, lat, lon, alt, covariance_enu)
        self.write_message(topic, msg, timestamp_ns)

    def write_transforms(
        self, t: int, transforms: Sequence[tuple[str, str, ArrayLike, float]], topic: str = "/tf"
    ) -> None:
        """(parent, child, Pose2 of the child in the parent, z) as one
        foxglove.FrameTransforms."""
        self.write_message(topic, frame_transforms_msg(t, transforms), t)

    def _write_frame(self, frame: Frame, t: int, data: bytes, fmt: str, new_fix: bool) -> None:
        tp = self.topics
        cam = frame.camera
        if cam.model == "pinhole" and cam.K is not None:
            msg = camera_calibration_msg(t, cam.width, cam.height, cam.K, cam.D)
            self.write_message(tp.calibration, msg, t)
        g = frame.gps
        if g is not None and new_fix:
            self.write_fix(tp.gps, g.timestamp_ns, g.lat, g.lon, g.alt, g.covariance_enu)
        if frame.odom is not None:
            self.write_pose(tp.odom, t, frame.odom, "odom")
        if frame.ground_truth is not None:
            self.write_pose(tp.ground_truth, t, frame.ground_truth, "map")
        self.write_message(tp.image, compressed_image_msg(t, data, fmt), t)


def write_log(
    path: str | os.PathLike[str],
    meta: SequenceMeta,
    frames: Iterable[Frame],
    **writer_options: Any,
) -> Path:
    """Write ``frames`` (any iterable, consumed lazily) to ``path``; returns the path."""
    with LogWriter(path, meta, **writer_options) as w:
        for frame in frames:
            w.write(frame)
    return w.path
