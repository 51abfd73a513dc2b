"""Batches of logs for ``localize`` and ``report``: which logs a command line names, and
which results are already done.

A ``LOG`` argument is an MCAP file, a rosbag2 folder (``metadata.yaml`` beside its
``.mcap`` files), a folder of those (searched recursively; a rosbag2 folder inside is one
log, its own ``.mcap`` files are not logs of their own), or a glob pattern (``*``, ``?``,
``[``; ``**`` recursive) of them; ``--manifest FILE`` adds one path or pattern per line
(relative to the manifest's folder; blank lines and ``#`` comments skipped). The logs are
deduplicated and sorted; a name that matches nothing is an error (a typo should not pass
as an empty batch).

A result is *done* (``--skip-done``) when it is a complete MCAP (its summary section
reads: a file cut short has none), holds exactly one ``/rho/log`` summary record (written
last, after the smoother), and that record counts as many frames as the input log has.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from mcap.reader import make_reader

from rho_track.errors import ConfigError
from rho_track.pipeline.keys import LOG_TOPIC
from rho_track.pipeline.results import Decoders, summary_record
from sequences.log.bag import BAG_METADATA
from sequences.log.reader import DATA_ERRORS

_GLOB = set("*?[")
_READ_ERRORS: tuple[type[BaseException], ...] = (*DATA_ERRORS, ValueError, KeyError, TypeError)


def _logs_in(folder: Path) -> list[Path]:
    """The logs inside ``folder``: rosbag2 folders (as one log each) and other .mcap files."""
    if (folder / BAG_METADATA).is_file():
        return [folder]
    bags = sorted(p.parent for p in folder.rglob(BAG_METADATA))
    files = [p for p in sorted(folder.rglob("*.mcap"))
             if not any(b == p.parent or b in p.parents for b in bags)]  # fmt: skip
    return sorted([*bags, *files])


def _expand(item: str, base: Path | None = None) -> list[Path]:
    p = Path(item) if base is None or os.path.isabs(item) else base / item
    if _GLOB & set(item):
        hits = [Path(h) for h in sorted(glob.glob(str(p), recursive=True))]
        out: list[Path] = []
        for h in hits:
            out += _logs_in(h) if h.is_dir() else [h]
        if not out:
            raise ConfigError(f"{item}: the pattern matches no log")
        return out
    if p.name == BAG_METADATA:
        return [p.parent]
    if p.is_dir():
        found = _logs_in(p)
        if not found:
            raise ConfigError(f"{p}: a folder without .mcap files or rosbag2 folders")
        return found
    return [p]  # a file (or a missing path: open_log names the problem)


def read_manifest(path: str | os.PathLike[str]) -> list[str]:
    m = Path(path)
    try:
        text = m.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{m}: unreadable manifest ({type(e).__name__}: {e})") from None
    return [
        ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")
    ]


def expand_logs(
    items: Iterable[str], manifests: Sequence[str | os.PathLike[str]] = ()
) -> list[Path]:
    """The logs named by ``items`` and the ``manifests`` (module docstring), deduplicated
    by resolved path, in sorted order."""
    found: list[Path] = []
    for it in items:
        found += _expand(str(it))
    for m in manifests:
        base = Path(m).parent
        for it in read_manifest(m):
            found += _expand(it, base)
    seen: dict[Path, Path] = {}
    for p in found:
        seen.setdefault(p.resolve(), p)
    if not seen:
        raise ConfigError("no logs given")
    return sorted(seen.values(), key=lambda p: str(p))


def result_frames(result: str | os.PathLike[str]) -> int | None:
    """The frames a result's ``/rho/log`` summary counts, or None when the result is
    missing, cut short (no summary section), unreadable or has no single summary."""
    p = Path(result)
    if not p.is_file():
        return None
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            ids = [c.id for c in summary.channels.values() if c.topic == LOG_TOPIC]
            counts = summary.statistics.channel_message_counts
            if len(ids) != 1 or counts.get(ids[0]) != 1:
                return None
            decode = Decoders("ros2" if summary.channels[ids[0]].message_encoding == "cdr"
                               else "foxglove")  # fmt: skip
            for schema, ch, msg in reader.iter_messages(topics=[LOG_TOPIC]):
                record = summary_record(decode(schema, ch, msg.data))
                return int(record.get("counts", {}).get("frames", -1))
    except _READ_ERRORS:
        return None
    return None


def is_done(result: str | os.PathLike[str], input_frames: int) -> bool:
    """Whether ``result`` is a complete result of a log of ``input_frames`` frames."""
    return result_frames(result) == input_frames
