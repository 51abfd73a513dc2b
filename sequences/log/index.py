"""What a log holds before streaming it: header, schemas, channels, the
``rho_track.sequence`` metadata and message counts, from the MCAP summary or, when the
summary is missing (a truncated recording), from a linear pass over the valid prefix."""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from rho_track._logger import logger
from rho_track.errors import LogError
from sequences.log.schema import METADATA_NAME

# What damaged bytes can raise inside mcap, protobuf, zstd and the cdr decoder.
DATA_ERRORS: tuple[type[BaseException], ...] = (
    McapError,
    DecodeError,
    zstandard.ZstdError,
    struct.error,
    ValueError,
    KeyError,
    IndexError,
    OverflowError,
    MemoryError,
    RuntimeError,  # lz4
    AssertionError,
    OSError,  # a seek to a damaged offset
)


@dataclass
class LogIndex:
    """What the reader knows before streaming: from the summary, or a linear scan."""

    header: Header
    summary: Summary | None  # None: no usable summary (read linearly)
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    metadata: dict[str, str] | None
    counts: dict[int, int] | None  # channel id -> message count, when known
    truncated: bool


def read_index(f: IO[bytes], path: Path, size: int) -> LogIndex:
    """The index of the open log ``f`` (``size`` bytes); LogError if it is not MCAP."""
    try:
        reader = SeekingReader(f, validate_crcs=True, record_size_limit=size)
        header = reader.get_header()
    except DATA_ERRORS as e:
        raise LogError(f"{path}: not an MCAP file ({type(e).__name__}: {e})") from None
    try:
        summary = reader.get_summary()
    except DATA_ERRORS:
        summary = None
    if summary is not None and summary.chunk_indexes:
        meta = None
        try:
            for rec in reader.iter_metadata():
                if rec.name == METADATA_NAME:
                    meta = dict(rec.metadata)
        except DATA_ERRORS as e:
            raise LogError(f"{path}: unreadable metadata record ({e})") from None
        counts = dict(summary.statistics.channel_message_counts) if summary.statistics else None
        return LogIndex(header, summary, summary.schemas, summary.channels, meta, counts, False)
    return _scan(f, path, size, header, truncated=summary is None)


def _scan(f: IO[bytes], path: Path, size: int, header: Header, truncated: bool) -> LogIndex:
    """A linear pass over the valid prefix: schemas, channels, metadata, counts."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    meta = None
    for rec in linear_records(f, size):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
        elif isinstance(rec, Metadata) and rec.name == METADATA_NAME:
            meta = dict(rec.metadata)
    if truncated:
        logger.warning("%s: no summary section (truncated log?); reading it linearly", path)
    return LogIndex(header, None, schemas, channels, meta, counts, truncated)


def linear_records(
    f: IO[bytes], size: int, on_prefix_end: Callable[[], None] | None = None
) -> Iterator[Any]:
    """Records of a linear read from the start, stopping quietly where the valid prefix
    ends (``on_prefix_end`` is called then)."""
    f.seek(0)
    it = StreamReader(f, validate_crcs=True, record_size_limit=size).records
    while True:
        try:
            rec = next(it)
        except StopIteration:
            return
        except DATA_ERRORS:
            if on_prefix_end is not None:
                on_prefix_end()
            return
        yield rec


def schema_name(index: LogIndex, ch: Channel) -> str:
    s = index.schemas.get(ch.schema_id)
    return s.name if s is not None else ""
