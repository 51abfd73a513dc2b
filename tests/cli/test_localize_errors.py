"""Bad input to ``rho-track localize`` / ``report``: one line on stderr, exit code 2."""

from __future__ import annotations

import logging
import re
import shutil
from pathlib import Path

import pytest

from rho_track.cli import main
from rho_track.pipeline.localize import LocalizeResult
from rho_track.pipeline.results import read_result
from tests.conftest import rewrite

# a tqdm progress bar: localize shows one when a log takes longer than its delay, which a
# loaded machine makes happen on these short logs; it is progress, not an error line
_PROGRESS = re.compile(r"^[\w .-]+: +\d+%\||^[\w .-]+: \d+/\d+ \w+s \(\d+ %\)")


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], what: str) -> None:
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    err = [ln for ln in lines if ln.strip() and not _PROGRESS.match(ln)]
    assert len(err) == 1 and err[0].startswith("rho-track: error:"), err
    assert what in err[0]


def test_missing_and_foreign_logs(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, checkpoint: Path
) -> None:
    out = str(tmp_path / "o.mcap")
    one_line_error(capsys, ["localize", str(tmp_path / "none.mcap"), "--osm", "helsinki",
                            "--out", out], "none.mcap")  # fmt: skip
    junk = tmp_path / "junk.mcap"
    junk.write_text("not an mcap file\n")
    one_line_error(capsys, ["localize", str(junk), "--osm", "helsinki", "--out", out], "junk")
    assert not Path(out).exists()


def test_bad_outputs_maps_and_checkpoints(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seq_log: Path, checkpoint: Path
) -> None:
    log = str(seq_log)
    ck = ["--checkpoint", str(checkpoint)]
    other = tmp_path / "other.mcap"
    shutil.copy(seq_log, other)
    one_line_error(capsys, ["localize", log, str(other), "--osm", "helsinki", "--out",
                            str(tmp_path / "x.mcap"), *ck], "output folder")  # fmt: skip
    one_line_error(capsys, ["localize", log, "--osm", "helsinki", "--out", log, *ck], "overwrite")
    out = tmp_path / "far.mcap"
    one_line_error(capsys, ["localize", log, "--osm", "bavaria_small", "--out", str(out), *ck],
                   "beyond the valid 25 km")  # fmt: skip
    bad_ck = ["--checkpoint", str(tmp_path / "no.safetensors")]
    argv = ["localize", log, "--osm", "helsinki", "--out", str(out), *bad_ck]
    one_line_error(capsys, argv, "no such checkpoint")
    one_line_error(capsys, ["localize", log, "--osm", str(tmp_path / "no.osm"), "--out",
                            str(out), *ck], "no.osm")  # fmt: skip


def test_a_log_searched_to_its_end_says_so(
    caplog: pytest.LogCaptureFixture, tmp_path: Path, seq_log: Path, checkpoint: Path
) -> None:
    """Four frames without GPS, searched near a hint (too few to localize): no error, every
    frame ``searching``, and the command's warnings say so."""
    log = rewrite(seq_log, tmp_path / "short.mcap", lambda f: f, lambda f, w: f.index > 3)
    out = tmp_path / "out.mcap"
    argv = ["localize", str(log), "--osm", "helsinki", "--out", str(out), "--gps", "off",
            "--initial-xy", "0,0", "--checkpoint", str(checkpoint),
            "--set", f"cache_dir={tmp_path / 'cache'}"]  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        assert main(argv) == 0
    assert "4 of 4 frame(s) were searching the map, not localized" in caplog.text
    assert read_result(out).states == ["searching"] * 4


def test_report_of_logs_that_were_not_localized(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seq_log: Path
) -> None:
    one_line_error(capsys, ["report", str(seq_log), "--out", str(tmp_path)], "/rho/pose")
    one_line_error(capsys, ["report", str(tmp_path / "no.mcap"), "--out", str(tmp_path)], "no.mcap")
    assert not (tmp_path / "report.json").exists()


def test_cli_localize_then_report(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, localized: LocalizeResult
) -> None:
    assert main(["report", str(localized.path), "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert "| per_frame |" in out and "report.json" in out
