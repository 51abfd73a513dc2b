"""Read sequence logs (docs/ARCHITECTURE.md, Sequence logs): Foxglove protobuf or ROS 2 (cdr)
MCAP files or rosbag2 folders of them, streamed as :class:`~sequences.frame.Frame`
records in time order.

``open_log(path)`` reads the header, the summary and the ``rho_track.sequence`` metadata
of every file and checks the topics; iterating over the reader streams the messages (each
pass reopens the files) through :class:`~sequences.log.assemble.FrameAssembler`, so memory
does not grow with the length of the log.

Where the log's ENU frame is: the metadata's origin; else ``origin`` (``--origin
LAT,LON``); else the first GPS fix, with a warning (sequences.log.origin). Ground truth
must be in that ENU frame: ground truth that is not is refused with a warning and left out
(sequences.log.ground_truth), never misread.

A log without a readable summary (a truncated file, a recording that was cut off) is read
linearly: the valid prefix is used and a warning gives the number of frames recovered.
Any other damage (a corrupt chunk, a message that does not decode) raises LogError.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema

from rho_track._logger import logger
from rho_track.errors import GeoError, LogError, RhoTrackError
from rho_track.geo import LocalFrame
from sequences.frame import CameraInfo, Frame, GpsFix, SequenceMeta
from sequences.log.assemble import Assembled, AssembleStats, FrameAssembler
from sequences.log.bag import log_files
from sequences.log.foxglove import decode_foxglove
from sequences.log.ground_truth import ground_truth_refusal
from sequences.log.images import decode_image, image_dims
from sequences.log.index import DATA_ERRORS, LogIndex, linear_records, read_index, schema_name
from sequences.log.origin import log_meta
from sequences.log.ros2 import Ros2Decoders
from sequences.log.schema import AuxMsg, ImageMsg, LogTopics
from sequences.log.topics import ChannelView, check_topics, select_topics


@dataclass
class _Part:
    """One MCAP file of the log."""

    path: Path
    size: int
    index: LogIndex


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
        origin: tuple[float, float] | None = None,
    ) -> None:
        self.path = Path(path)
        self.decode_images = decode_images
        self.max_gap_ns = round(max_gap_s * 1e9)
        self.stats: AssembleStats | None = None  # of the last complete pass
        self.ground_truth_refused: str | None = None  # why, when it was
        self._prefix_ended = False  # a linear read stopped at damaged bytes
        self.files = log_files(self.path)
        self._parts = [self._open_part(f) for f in self.files]
        self._channels = self._merge_channels()
        self.family, self.topics = select_topics(self._channels, topics, self.path)
        self._roles = check_topics(self._channels, self.family, self.topics, self.path)
        self.meta = self._read_meta(origin)
        self._check_ground_truth()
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

    def _open_part(self, path: Path) -> _Part:
        try:
            size = path.stat().st_size
            with open(path, "rb") as f:
                return _Part(path, size, read_index(f, path, size))
        except OSError as e:
            raise LogError(f"{path}: cannot read ({e.strerror or e})") from None

    def _merge_channels(self) -> list[ChannelView]:
        """One view per topic over all files (counts summed; None if a file has none)."""
        views: dict[str, ChannelView] = {}
        for part in self._parts:
            idx = part.index
            for cid, ch in sorted(idx.channels.items()):
                n = None if idx.counts is None else idx.counts.get(cid, 0)
                v = ChannelView(ch.topic, schema_name(idx, ch), ch.message_encoding, n)
                old = views.get(ch.topic)
                if old is None:
                    views[ch.topic] = v
                    continue
                if (old.schema, old.encoding) != (v.schema, v.encoding):
                    raise LogError(
                        f"{part.path}: topic {ch.topic} has schema {v.schema!r} here and "
                        f"{old.schema!r} in an earlier file of the log"
                    )
                total = None if old.messages is None or n is None else old.messages + n
                views[ch.topic] = ChannelView(old.topic, old.schema, old.encoding, total)
        return list(views.values())

    def _read_meta(self, origin: tuple[float, float] | None) -> SequenceMeta:
        rec = next((p.index.metadata for p in self._parts if p.index.metadata is not None), None)
        gps = (m for _, m in self._messages(roles={"gps"}))  # read only without a record
        return log_meta(self.path, rec, origin, self.family, self.has_role("calibration"), gps)

    def _check_ground_truth(self) -> None:
        """Refuse ground truth that is not in the log's ENU frame (sequences.log.ground_truth)."""
        if not self.has_role("ground_truth"):
            return
        messages = self._messages(roles={"ground_truth", "gps"})
        why = ground_truth_refusal(self.meta, self.topics.ground_truth, messages, self.max_gap_ns)
        if why is not None:
            self._refuse_ground_truth(why)

    def _refuse_ground_truth(self, why: str) -> None:
        self.ground_truth_refused = why
        kept = {t: tuple(r for r in rs if r != "ground_truth") for t, rs in self._roles.items()}
        self._roles = {t: rs for t, rs in kept.items() if rs}
        self.meta.extra["ground_truth_refused"] = why
        logger.warning("%s: %s; ground truth left out", self.path, why)

    # ------------------------------------------------------------ properties

    @property
    def truncated(self) -> bool:
        return any(p.index.truncated for p in self._parts)

    @property
    def header_profile(self) -> str:
        return self._parts[0].index.header.profile

    @property
    def origin_source(self) -> str:
        """metadata | given | first_gps_fix: where the ENU origin came from."""
        return self.meta.extra.get("origin_source", "metadata")

    @property
    def frame_count(self) -> int:
        """Number of image messages in the log (frames dropped while reading, e.g. images
        that do not decode, are counted in ``stats`` after a pass)."""
        counts = [c.messages for c in self._channels if "image" in self._roles.get(c.topic, ())]
        if all(n is not None for n in counts):
            return sum(n for n in counts if n is not None)
        return sum(1 for role, _ in self._messages(roles={"image"}))

    def __len__(self) -> int:
        return self.frame_count

    def channels(self) -> list[tuple[str, str, str, int | None]]:
        """(topic, schema, message encoding, message count or None) of every topic."""
        return [(c.topic, c.schema, c.encoding, c.messages) for c in self._channels]

    def has_role(self, role: str) -> bool:
        return any(role in rs for rs in self._roles.values())

    # ------------------------------------------------------------ streaming

    def _messages(self, roles: set[str] | None = None) -> Iterator[tuple[str, ImageMsg | AuxMsg]]:
        """(role, neutral record) of the selected roles, in log-time order over all files
        (file order for a file read linearly)."""
        self._prefix_ended = False
        streams = [self._part_messages(p, roles) for p in self._parts]
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams, key=lambda x: x[0])
        for _, role, rec in merged:
            yield role, rec

    def _part_messages(
        self, part: _Part, roles: set[str] | None
    ) -> Iterator[tuple[int, str, ImageMsg | AuxMsg]]:
        wanted: dict[int, tuple[str, ...]] = {}
        for cid, ch in part.index.channels.items():
            rs = tuple(r for r in self._roles.get(ch.topic, ()) if roles is None or r in roles)
            if rs:
                wanted[cid] = rs
        if not wanted:
            return
        ros2 = Ros2Decoders() if self.family == "ros2" else None  # per file: schema ids repeat
        with open(part.path, "rb") as f:
            if part.index.summary is not None:
                reader = SeekingReader(f, validate_crcs=True, record_size_limit=part.size)
                topics = [part.index.channels[cid].topic for cid in wanted]
                stream: Iterator[tuple[Schema | None, Channel, Message]] = reader.iter_messages(
                    topics=topics, log_time_order=True
                )
            else:
                stream = self._linear(f, part, wanted)
            n = 0
            while True:
                try:
                    item = next(stream, None)
                    if item is None:
                        return
                    schema, channel, message = item
                    recs: list[tuple[str, ImageMsg | AuxMsg]] = []
                    for role in wanted[channel.id]:
                        if ros2 is not None:
                            assert schema is not None
                            recs += [(role, r) for r in ros2.decoder(role, schema)(message.data)]
                        else:
                            name = schema.name if schema is not None else ""
                            recs.append((role, decode_foxglove(role, message.data, name)))
                except DATA_ERRORS as e:
                    raise LogError(
                        f"{part.path}: corrupt log after {n} message(s) ({type(e).__name__}: {e})"
                    ) from None
                n += 1
                for role, rec in recs:
                    yield message.log_time, role, rec

    def _linear(
        self, f: IO[bytes], part: _Part, wanted: dict[int, Any]
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in linear_records(f, part.size, self._on_prefix_end):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message) and rec.channel_id in wanted:
                ch = channels.get(rec.channel_id)
                if ch is not None:
                    yield schemas.get(ch.schema_id), ch, rec

    def __iter__(self) -> Iterator[Frame]:
        aux = {r for rs in self._roles.values() for r in rs if r != "image"}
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
        if self.truncated or self._prefix_ended:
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
        msg = a.image
        if self.decode_images:
            image = decode_image(msg)
            if image is None:
                return None
            h, w = image.shape[:2]
        else:
            image = None
            size = image_dims(msg)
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
            # compressed bytes to copy as they are; a raw image is re-encoded by a writer
            extra={"image_bytes": msg.data, "image_format": msg.format} if msg.raw is None else {},
        )


def open_log(
    path: str | os.PathLike[str],
    *,
    decode_images: bool = True,
    topics: LogTopics | Mapping[str, str] | None = None,
    max_gap_s: float = 1.0,
    origin: tuple[float, float] | None = None,
) -> LogReader:
    """Open a sequence log: a Foxglove protobuf or ROS 2 MCAP file, or a rosbag2 folder.

    ``topics`` overrides topic names per role (``{"image": "/cam/compressed"}``) on top of
    the defaults of the family found in the file; ``decode_images=False`` leaves
    ``Frame.image`` None (the compressed bytes are in ``frame.extra["image_bytes"]``);
    ``max_gap_s`` bounds how far in time GPS, odometry and ground truth may be from a frame
    (see sequences.log.assemble); ``origin`` (lat, lon) places a log without metadata.
    Raises LogError for anything unusable.
    """
    try:
        return LogReader(
            path, decode_images=decode_images, topics=topics, max_gap_s=max_gap_s, origin=origin
        )
    except RhoTrackError:
        raise
    except OSError as e:
        raise LogError(f"{path}: cannot read ({e.strerror or e})") from None
