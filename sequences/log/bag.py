"""The MCAP files of a log: one ``.mcap`` file, or a rosbag2 directory (what ``ros2 bag
record`` writes: ``metadata.yaml`` and one or more ``.mcap`` files split by size or
duration), read as one log with its files in the order ``metadata.yaml`` lists them
(file name order without it)."""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from rho_track.errors import LogError

BAG_METADATA = "metadata.yaml"


def log_files(path: str | os.PathLike[str]) -> list[Path]:
    """The MCAP files of the log at ``path`` (a file, a rosbag2 directory or its
    metadata.yaml); LogError when there are none or the bag is not stored as MCAP."""
    p = Path(path)
    if p.is_file() and p.name == BAG_METADATA:
        p = p.parent
    if p.is_file():
        return [p]
    if not p.exists():
        raise LogError(f"{p}: no such file or folder")
    if not p.is_dir():
        raise LogError(f"{p}: not a file or a folder")
    meta = p / BAG_METADATA
    if meta.is_file():
        files = _from_metadata(meta)
    else:
        files = sorted(q.name for q in p.glob("*.mcap"))
    if not files:
        raise LogError(f"{p}: a folder without .mcap files (a log is an MCAP file or a rosbag2)")
    out = [p / f for f in files]
    missing = [str(f) for f in out if not f.is_file()]
    if missing:
        raise LogError(f"{p}: {BAG_METADATA} lists files that are missing: {', '.join(missing)}")
    return out


def _from_metadata(meta: Path) -> list[str]:
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise LogError(f"{meta}: unreadable rosbag2 metadata ({type(e).__name__}: {e})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise LogError(f"{meta}: not rosbag2 metadata (no rosbag2_bagfile_information)")
    storage = str(info.get("storage_identifier", "mcap"))
    if storage != "mcap":
        raise LogError(
            f"{meta.parent}: a rosbag2 stored as {storage!r}; only MCAP is read "
            f"(convert it: ros2 bag convert -i {meta.parent} -o out.yaml with storage_id: mcap)"
        )
    files = info.get("relative_file_paths") or []
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise LogError(f"{meta}: relative_file_paths is not a list of file names")
    return [f for f in files if f.endswith(".mcap")] or files
