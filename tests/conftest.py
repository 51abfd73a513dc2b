"""Fixtures shared by the pipeline tests (tests/pipeline/) and the command-line tests
(tests/cli/): the checkpoint, a short rendered held-out sequence (built once per test run),
its localized result, and rewritten variants of it."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rho_track.geo import LocalFrame
from rho_track.model.checkpoint import shipped_checkpoint
from rho_track.pipeline.demo import DemoConfig, render_sequence
from rho_track.pipeline.localize import LocalizeConfig, LocalizeResult, localize
from sequences import Frame, GpsFix, LogWriter, open_log

FRAMES = 16


@pytest.fixture(scope="session")
def checkpoint() -> Path:
    """The shipped checkpoint (``RHO_TRACK_TEST_CHECKPOINT`` overrides it)."""
    env = os.environ.get("RHO_TRACK_TEST_CHECKPOINT")
    p = Path(env) if env else shipped_checkpoint()
    assert p.exists(), f"{p}: checkpoint missing"
    return p


@pytest.fixture(scope="session")
def seq_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """16 frames of the demo's held-out sequence (512 x 256 panoramas)."""
    path = tmp_path_factory.mktemp("seq") / "seq.mcap"
    render_sequence(path, DemoConfig(frames=FRAMES))
    return path


@pytest.fixture(scope="session")
def localized(
    seq_log: Path, checkpoint: Path, tmp_path_factory: pytest.TempPathFactory
) -> LocalizeResult:
    out = tmp_path_factory.mktemp("loc") / "seq.rho.mcap"
    return localize(seq_log, "helsinki", out, LocalizeConfig(), checkpoint)


Edit = Callable[[Frame, LogWriter], bool]  # write the frame yourself and return True, or not


def rewrite(src: Path, dst: Path, edit: Callable[[Frame], Frame], raw: Edit | None = None) -> Path:
    """Copy a log frame by frame through ``edit`` (and ``raw`` for hand-made messages)."""
    reader = open_log(src)
    with LogWriter(dst, reader.meta) as w:
        for f in reader:
            f = edit(f)
            if raw is not None and raw(f, w):
                continue
            w.write(f, image_bytes=f.extra["image_bytes"], image_format="jpeg")
    return dst


def truth(path: Path) -> np.ndarray:
    return np.stack([f.ground_truth for f in open_log(path, decode_images=False)])


def shift_gps(first: int, dx: float, origin: tuple[float, float] = (60.1716313, 24.9442949)):
    """Move the GPS fixes of frames ``first``.. by ``dx`` metres east (``origin``: the
    log's ENU origin, by default the bundled Helsinki map's)."""
    enu = LocalFrame(*origin)

    def edit(f: Frame) -> Frame:
        if f.index < first or f.gps is None:
            return f
        g = f.gps
        x, y = g.xy[0] + dx, g.xy[1]
        lat, lon, _ = enu.from_enu(x, y, 0.0)
        fix = GpsFix(g.timestamp_ns, float(lat), float(lon), g.alt, (x, y), g.covariance_enu)
        return dataclasses.replace(f, gps=fix)

    return edit
