"""Read sequence logs (docs/ARCHITECTURE.md, Sequence logs): Foxglove protobuf or ROS 2 (cdr)
MCAP files,
streamed as :class:`~sequences.frame.Frame` records in time order.

``open_log(path)`` reads the header, the summary and the ``rho_track.sequence`` metadata
and checks the topics; iterating over the reader streams the messages (each pass reopens
the file) through :class:`~sequences.log.assemble.FrameAssembler`, so memory does not grow
with the length of the log.

A log without a readable summary (a truncated file, a recording that was cut off) is read
linearly: the valid prefix is used and a warning gives the number of frames recovered.
Any other damage (a corrupt chunk, a message that does not decode) raises LogError.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema

from rho_track._logger import logger
from rho_track.errors import GeoError, LogError, RhoTrackError
from rho_track.geo import LocalFrame
from sequences.frame import CameraInfo, CameraModel, Frame, GpsFix, SequenceMeta
from sequences.log.assemble import Assembled, AssembleStats, FrameAssembler
from sequences.log.index import DATA_ERRORS, linear_records, read_index, schema_name
from sequences.log.ros2 import Ros2Decoders
from sequences.log.schema import (
    METADATA_NAME,
    AuxMsg,
    ImageMsg,
    LogTopics,
    decode_foxglove,
    image_size,
    meta_from_record,
)
from sequences.log.topics import check_topics, select_topics


def decode_image(data: bytes) -> np.ndarray | None:
    """JPEG/PNG bytes -> RGB ``[H x W x 3]`` uint8, None if they do not decode."""
    if not data:
        return None
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.ndim != 3:
        return None
    return np.ascontiguousarray(bgr[:, :, ::-1])


class LogReader:
    """An opened sequence log. Iterate for Frames; ``len()`` is the number of image
    messages (from the summary, without decoding anything)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        decode_images: bool = True,
        topics: LogTopics | Mapping[str, str] | None = None,
        max_gap_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.decode_images = decode_images
        self.max_gap_ns = round(max_gap_s * 1e9)
        self.stats: AssembleStats | None = None  # of the last complete pass
        self._prefix_ended = False  # a linear read stopped at damaged bytes
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such file")
        self._size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            self._index = read_index(f, self.path, self._size)
        self.family, self.topics = select_topics(self._index, topics, self.path)
        self._roles = check_topics(self._index, self.family, self.topics, self.path)
        self.meta = self._read_meta()
        self._enu = LocalFrame(self.meta.origin_lat, self.meta.origin_lon)
        if self.meta.camera_model == "pinhole" and not self.has_role("calibration"):
            logger.warning(
                "%s: pinhole log without a calibration topic %s; frames have K=None",
                self.path, self.topics.calibration,
            )  # fmt: skip

    # ------------------------------------------------------------ opening

    def _err(self, what: str) -> LogError:
        return LogError(f"{self.path}: {what}")

    def _on_prefix_end(self) -> None:
        self._prefix_ended = True

    def _schema_name(self, ch: Channel) -> str:
        return schema_name(self._index, ch)

    def _read_meta(self) -> SequenceMeta:
        rec = self._index.metadata
        if rec is not None:
            try:
                return meta_from_record(rec)
            except ValueError as e:
                raise self._err(str(e)) from None
        # No metadata (e.g. a ROS 2 recording): origin at the first GPS fix.
        fix = next((m for role, m in self._messages() if role == "gps" and _valid_fix(m)), None)
        if fix is None:
            raise self._err(
                f"no {METADATA_NAME!r} metadata record and no GPS fix: cannot place the log"
            )
        has_calib = "calibration" in self._roles.values()
        model: CameraModel = "pinhole" if has_calib else "equirectangular"
        logger.warning(
            "%s: no %s metadata; origin at the first GPS fix, camera model %s (%s)",
            self.path, METADATA_NAME, model,
            "a calibration topic is present" if has_calib else "no calibration topic",
        )  # fmt: skip
        return SequenceMeta(
            origin_lat=float(fix.lat),  # type: ignore[union-attr]
            origin_lon=float(fix.lon),  # type: ignore[union-attr]
            camera_model=model,
            camera_height_m=float("nan"),
            source=self.family,
            name=self.path.stem,
        )

    # ------------------------------------------------------------ properties

    @property
    def truncated(self) -> bool:
        return self._index.truncated

    @property
    def header_profile(self) -> str:
        return self._index.header.profile

    @property
    def frame_count(self) -> int:
        """Number of image messages in the log (frames dropped while reading, e.g. images
        that do not decode, are counted in ``stats`` after a pass)."""
        image_ids = [cid for cid, role in self._roles.items() if role == "image"]
        if self._index.counts is not None:
            return sum(self._index.counts.get(cid, 0) for cid in image_ids)
        return sum(1 for role, _ in self._messages(roles={"image"}))

    def __len__(self) -> int:
        return self.frame_count

    def channels(self) -> list[tuple[str, str, str, int | None]]:
        """(topic, schema, message encoding, message count or None) of every channel."""
        out = []
        for cid, ch in sorted(self._index.channels.items()):
            n = None if self._index.counts is None else self._index.counts.get(cid, 0)
            out.append((ch.topic, self._schema_name(ch), ch.message_encoding, n))
        return out

    def has_role(self, role: str) -> bool:
        return role in self._roles.values()

    # ------------------------------------------------------------ streaming

    def _messages(self, roles: set[str] | None = None) -> Iterator[tuple[str, ImageMsg | AuxMsg]]:
        """(role, neutral record) of the selected topics, in log-time order (file order for
        a log read linearly)."""
        wanted = {cid: r for cid, r in self._roles.items() if roles is None or r in roles}
        ros2 = Ros2Decoders() if self.family == "ros2" else None
        self._prefix_ended = False
        with open(self.path, "rb") as f:
            if self._index.summary is not None:
                reader = SeekingReader(f, validate_crcs=True, record_size_limit=self._size)
                topics = [self._index.channels[cid].topic for cid in wanted]
                stream: Iterator[tuple[Schema | None, Channel, Message]] = reader.iter_messages(
                    topics=topics, log_time_order=True
                )
            else:
                stream = self._linear(f, wanted)
            n = 0
            while True:
                try:
                    item = next(stream, None)
                    if item is None:
                        return
                    schema, channel, message = item
                    role = wanted[channel.id]
                    if ros2 is not None:
                        assert schema is not None
                        rec = ros2.decoder(role, schema)(message.data)
                    else:
                        rec = decode_foxglove(role, message.data)
                except DATA_ERRORS as e:
                    raise self._err(
                        f"corrupt log after {n} message(s) ({type(e).__name__}: {e})"
                    ) from None
                n += 1
                yield role, rec

    def _linear(
        self, f: IO[bytes], wanted: dict[int, str]
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in linear_records(f, self._size, self._on_prefix_end):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message) and rec.channel_id in wanted:
                ch = channels.get(rec.channel_id)
                if ch is not None:
                    yield schemas.get(ch.schema_id), ch, rec

    def __iter__(self) -> Iterator[Frame]:
        aux = {r for r in self._roles.values() if r != "image"}
        asm = FrameAssembler(aux, self.max_gap_ns)
        undecodable = 0
        index = 0
        for a in self._assembled(asm):
            frame = self._frame(a, index)
            if frame is None:
                undecodable += 1
                continue
            index += 1
            yield frame
        asm.stats.skipped["image: does not decode"] += undecodable
        self.stats = asm.stats
        self._report(asm.stats, index, undecodable)

    def _assembled(self, asm: FrameAssembler) -> Iterator[Assembled]:
        """The frames ``asm`` assembles from the messages, then the ones it holds back."""
        for role, rec in self._messages():
            yield from asm.push(role, rec)
        yield from asm.finish()

    def _report(self, stats: AssembleStats, frames: int, undecodable: int) -> None:
        if self._index.truncated or self._prefix_ended:
            logger.warning(
                "%s: truncated log; recovered %d frame(s) from its valid prefix", self.path, frames
            )
        if stats.non_monotonic_images:
            logger.warning(
                "%s: dropped %d image(s) whose timestamp is not after the previous one",
                self.path, stats.non_monotonic_images,
            )  # fmt: skip
        for what, n in sorted(stats.skipped.items()):
            if n:
                logger.warning("%s: skipped %d %s message(s)", self.path, n, what)
        for role, n in sorted(stats.missing.items()):
            logger.warning(
                "%s: %d of %d frame(s) have no %s sample within %.2f s",
                self.path, n, stats.images, role, self.max_gap_ns / 1e9,
            )  # fmt: skip
        if frames == 0:
            raise self._err("no usable frames")

    def _frame(self, a: Assembled, index: int) -> Frame | None:
        data = a.image.data
        if self.decode_images:
            image = decode_image(data)
            if image is None:
                return None
            h, w = image.shape[:2]
        else:
            image = None
            size = image_size(data)
            if size is None:
                return None
            w, h = size
        if self.meta.camera_model == "pinhole":
            c = a.calibration
            if c is not None:
                camera = CameraInfo("pinhole", w, h, c.K.copy(), c.D)
            else:
                camera = CameraInfo("pinhole", w, h)
        else:
            camera = CameraInfo("equirectangular", w, h)
        gps = None
        if a.gps is not None:
            f = a.gps
            try:
                xy = self._enu.to_enu_xy(f.lat, f.lon)
            except GeoError:
                xy = np.array([np.nan, np.nan])
            gps = GpsFix(
                f.timestamp_ns, f.lat, f.lon, f.alt, (float(xy[0]), float(xy[1])), f.covariance_enu
            )
        return Frame(
            index=index,
            timestamp_ns=a.image.timestamp_ns,
            image=image,
            camera=camera,
            gps=gps,
            odom=a.odom,
            ground_truth=a.ground_truth,
            extra={"image_bytes": data, "image_format": a.image.format},
        )


def _valid_fix(m: Any) -> bool:
    return bool(np.isfinite(getattr(m, "lat", np.nan)) and np.isfinite(getattr(m, "lon", np.nan)))


def open_log(
    path: str | os.PathLike[str],
    *,
    decode_images: bool = True,
    topics: LogTopics | Mapping[str, str] | None = None,
    max_gap_s: float = 1.0,
) -> LogReader:
    """Open a sequence log (Foxglove protobuf or ROS 2 MCAP).

    ``topics`` overrides topic names per role (``{"image": "/cam/compressed"}``) on top of
    the defaults of the family found in the file; ``decode_images=False`` leaves
    ``Frame.image`` None (the compressed bytes are in ``frame.extra["image_bytes"]``);
    ``max_gap_s`` bounds how far in time GPS, odometry and ground truth may be from a frame
    (see sequences.log.assemble). Raises LogError for anything unusable.
    """
    try:
        return LogReader(path, decode_images=decode_images, topics=topics, max_gap_s=max_gap_s)
    except RhoTrackError:
        raise
    except OSError as e:
        raise LogError(f"{path}: cannot read ({e.strerror or e})") from None
