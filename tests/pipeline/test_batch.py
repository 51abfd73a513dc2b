"""Batches of logs: folders, globs and manifests; ``--skip-done`` (verified, not just
present); a failing log does not stop the batch; Ray gives the same results as one-by-one
runs."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from rho_track.cli import main
from rho_track.errors import ConfigError
from rho_track.pipeline.batch import (
    expand_logs,
    is_done,
    localize_batch,
    output_paths,
    result_frames,
)
from rho_track.pipeline.localize import LocalizeConfig
from rho_track.pipeline.results import read_result
from sequences import LogWriter, open_log
from tests.conftest import shift_gps

FIRST = 8  # frames of each batch log (the sequence's first ones: short, to keep CI fast)


def _first_frames(src: Path, dst: Path, edit=lambda f: f) -> Path:
    reader = open_log(src)
    with LogWriter(dst, reader.meta) as w:
        for f in reader:
            if f.index >= FIRST:
                break
            f = edit(f)
            w.write(f, image_bytes=f.extra["image_bytes"], image_format="jpeg")
    return dst


@pytest.fixture(scope="module")
def three_logs(seq_log: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three short logs in a folder tree: the sequence's first frames, and two with moved
    GPS fixes."""
    root = tmp_path_factory.mktemp("batch")
    (root / "a").mkdir()
    (root / "b").mkdir()
    _first_frames(seq_log, root / "a" / "drive.mcap")
    _first_frames(seq_log, root / "b" / "drive.mcap", shift_gps(4, 6.0))
    _first_frames(seq_log, root / "b" / "other.mcap", shift_gps(0, -4.0))
    return [root / "a" / "drive.mcap", root / "b" / "drive.mcap", root / "b" / "other.mcap"]


def test_folders_globs_and_manifests_name_the_same_logs(
    three_logs: list[Path], tmp_path: Path
) -> None:
    root = three_logs[0].parents[1]
    assert expand_logs([str(root)]) == sorted(three_logs)
    assert expand_logs([str(root / "**" / "*.mcap")]) == sorted(three_logs)
    man = tmp_path / "logs.txt"
    man.write_text(f"# two of them\n{three_logs[2]}\n\n{three_logs[0]}\n{three_logs[0]}\n")
    assert expand_logs([], [man]) == sorted([three_logs[0], three_logs[2]])
    with pytest.raises(ConfigError, match="matches no log"):
        expand_logs([str(root / "*.nope")])
    # the same name in two folders: results keep the folders below their common one
    outs = output_paths(three_logs, tmp_path / "out")
    assert [o.relative_to(tmp_path / "out").as_posix() for o in outs] == [
        "a/drive.rho.mcap", "b/drive.rho.mcap", "b/other.rho.mcap"]  # fmt: skip


def test_skip_done_skips_a_complete_result_and_redoes_a_truncated_one(
    three_logs: list[Path], tmp_path: Path, checkpoint: Path
) -> None:
    out = tmp_path / "out"
    cfg = LocalizeConfig(smooth="none")
    first = localize_batch(three_logs[:2], "helsinki", out, cfg, checkpoint, progress=False)
    assert len(first.results) == 2 and not first.failed
    done, cut = first.results[0].path, first.results[1].path
    assert result_frames(done) == FIRST and is_done(done, FIRST)
    data = cut.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # a result cut short (a copy interrupted, say)
    assert result_frames(cut) is None
    before = done.stat().st_mtime_ns
    again = localize_batch(three_logs[:2], "helsinki", out, cfg, checkpoint, progress=False,
                           skip_done=True)  # fmt: skip
    assert [p for p, _ in again.skipped] == [three_logs[0]]
    assert [r.log for r in again.results] == [three_logs[1]]
    assert done.stat().st_mtime_ns == before and is_done(cut, FIRST)


def test_a_failing_log_is_reported_and_the_batch_goes_on(
    three_logs: list[Path], tmp_path: Path, checkpoint: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    junk = tmp_path / "in" / "junk.mcap"
    junk.parent.mkdir()
    junk.write_text("not an mcap\n")
    shutil.copy(three_logs[2], tmp_path / "in" / "good.mcap")
    rc = main(["localize", str(tmp_path / "in"), "--osm", "helsinki", "--out",
               str(tmp_path / "out"), "--checkpoint", str(checkpoint), "--smooth", "none",
               "--report", str(tmp_path / "rep")])  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 2
    assert "junk.mcap" in cap.err and "Traceback" not in cap.err
    assert "batch: 1 localized, 0 skipped as done, 1 failed, of 2 logs" in cap.out
    assert (tmp_path / "out" / "good.rho.mcap").is_file()
    assert not (tmp_path / "out" / "junk.rho.mcap").exists()
    assert (tmp_path / "rep" / "report.json").is_file()  # the batch's report, over what worked


def test_ray_batch_equals_one_by_one_runs(
    three_logs: list[Path], tmp_path: Path, checkpoint: Path
) -> None:
    pytest.importorskip("ray")
    cfg = LocalizeConfig()
    seq = localize_batch(three_logs, "helsinki", tmp_path / "seq", cfg, checkpoint,
                         progress=False)  # fmt: skip
    ray = localize_batch(three_logs, "helsinki", tmp_path / "ray", cfg, checkpoint, workers=2,
                         progress=False, engine="ray")  # fmt: skip
    assert not seq.failed and not ray.failed
    assert [r.log for r in ray.results] == [r.log for r in seq.results]
    for a, b in zip(seq.results, ray.results, strict=True):
        ra, rb = read_result(a.path), read_result(b.path)
        for k in ("per_frame", "filtered", "smoothed"):
            np.testing.assert_array_equal(ra.tracks[k], rb.tracks[k])  # bit for bit
            np.testing.assert_array_equal(ra.covariance[k], rb.covariance[k])
        assert a.counts == b.counts
