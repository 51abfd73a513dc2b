"""Progress of long work, the same way everywhere: a tqdm bar on a terminal; on anything
else (a log file, CI, a pipe) a plain line every 10 % or 30 s instead of carriage-return
updates (a log of one ``localize`` run once held ~120 updates on one line); nothing with
``--quiet`` or with ``TQDM_DISABLE`` set (tqdm's own variable, honoured even where a
caller passes ``disable``)."""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Protocol, Self

_state = {"quiet": False}
LINE_EVERY_S = 30.0
LINE_EVERY_FRACTION = 0.1
LINE_MIN_INTERVAL_S = 5.0  # a short run gets its last line only, not ten in a second


def set_quiet(quiet: bool) -> None:
    """``--quiet``: no progress at all (the CLI sets it)."""
    _state["quiet"] = bool(quiet)


def _env_disabled() -> bool:
    v = os.environ.get("TQDM_DISABLE", "")
    return v.strip().lower() not in ("", "0", "false", "no")


def enabled() -> bool:
    """Whether progress is shown at all (not quiet, TQDM_DISABLE unset)."""
    return not _state["quiet"] and not _env_disabled()


class Bar(Protocol):
    n: int

    def update(self, n: int = 1) -> Any: ...
    def close(self) -> None: ...
    def __enter__(self) -> Self: ...
    def __exit__(self, *exc: Any) -> None: ...


class _Silent:
    def __init__(self) -> None:
        self.n = 0

    def update(self, n: int = 1) -> None:
        self.n += n

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class LineProgress(_Silent):
    """A line on stderr every 10 % of ``total`` (at most one per ``min_interval_s``) or
    every 30 s, and one at the end."""

    def __init__(
        self,
        total: int | None,
        desc: str,
        unit: str,
        stream: Any = None,
        min_interval_s: float = LINE_MIN_INTERVAL_S,
    ) -> None:
        super().__init__()
        self.total, self.desc, self.unit = total, desc, unit
        self.min_interval_s = min_interval_s
        self.stream = stream if stream is not None else sys.stderr
        self._t0 = self._last_t = time.monotonic()
        self._last_n = 0
        self._closed = False

    def _line(self) -> None:
        dt = time.monotonic() - self._t0
        rate = self.n / dt if dt > 0 else 0.0
        if self.total:
            pct = 100.0 * self.n / self.total
            left = (self.total - self.n) / rate if rate > 0 else float("nan")
            eta = f", {left:.0f} s left" if self.n < self.total and left == left else ""
            what = f"{self.n}/{self.total} {self.unit}s ({pct:.0f} %)"
        else:
            what, eta = f"{self.n} {self.unit}s", ""
        self.stream.write(f"{self.desc}: {what}, {rate:.2f} {self.unit}s/s, {dt:.0f} s{eta}\n")
        self.stream.flush()
        self._last_t, self._last_n = time.monotonic(), self.n

    def update(self, n: int = 1) -> None:
        super().update(n)
        step = (self.total or 0) * LINE_EVERY_FRACTION
        since = time.monotonic() - self._last_t
        step_due = step and self.n - self._last_n >= step and since >= self.min_interval_s
        if since >= LINE_EVERY_S or step_due:
            self._line()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.n != self._last_n or self.n == 0:
                self._line()


def progress_bar(
    total: int | None, desc: str, unit: str = "frame", delay: float = 0.5, disable: bool = False
) -> Bar:
    """A progress bar for ``total`` items (None: unknown): tqdm on a terminal, lines
    elsewhere, silent when disabled, quiet or TQDM_DISABLE."""
    if disable or not enabled():
        return _Silent()
    if sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, delay=delay)
    return LineProgress(total, desc, unit)
