"""Bad input to ``rho-track localize`` / ``report``: one line on stderr, exit code 2."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from rho_track.cli import main
from rho_track.pipeline.localize import LocalizeResult
from tests.conftest import rewrite, shift_gps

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


def test_a_log_entirely_off_the_map(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seq_log: Path, checkpoint: Path
) -> None:
    log = rewrite(seq_log, tmp_path / "far.mcap", shift_gps(0, 5000.0))
    out = tmp_path / "out.mcap"
    argv = ["localize", str(log), "--osm", "helsinki", "--out", str(out)]
    one_line_error(capsys, [*argv, "--checkpoint", str(checkpoint)], "no frame could be localized")
    assert not out.exists()  # nothing half-written under the final name
    assert not list(tmp_path.glob(".*.part"))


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
