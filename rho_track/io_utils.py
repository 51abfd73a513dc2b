"""Atomic file output: nothing is ever left half-written under its final name."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from rho_track.errors import OutputError


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a temporary file beside ``path`` for binary writing; rename it on success.

    On any exception the temporary file is removed and ``path`` is left untouched. A file
    that cannot be created, written or renamed is an ``OutputError`` naming it.
    """
    final = Path(path)
    if final.is_dir():
        raise OutputError(f"{final}: is a folder; give a file name")
    for up in final.parents:  # the nearest existing ancestor must be a folder
        if up.exists():
            if not up.is_dir():
                raise OutputError(f"{up}: exists and is not a folder")
            break
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".part", dir=final.parent)
    except OSError as e:
        raise OutputError(f"{final}: cannot write here ({e.strerror or e})") from None
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            try:
                f.flush()
                os.fsync(f.fileno())
            except OSError as e:
                raise OutputError(f"{final}: cannot write ({e.strerror or e})") from None
        try:
            os.replace(tmp, final)
        except OSError as e:
            raise OutputError(f"{final}: cannot rename into place ({e.strerror or e})") from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def writable_folder(path: str | os.PathLike[str]) -> Path:
    """Make the folder ``path`` (and its parents) or fail with an ``OutputError``: checked
    before long work starts, so nothing is left behind by a run that cannot finish."""
    p = Path(path)
    for up in (p, *p.parents):  # the nearest existing one must be a folder
        if up.exists():
            if not up.is_dir():
                raise OutputError(f"{up}: exists and is not a folder")
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".rho-track-probe.", dir=p)
    except OSError as e:
        raise OutputError(f"{p}: cannot write here ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(probe)
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_open(path) as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically and return the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))
