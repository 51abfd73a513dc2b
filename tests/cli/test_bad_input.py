"""Bad input tried as a new user would (issue 17's list): each ends in one line on stderr
and exit code 2, never a traceback, and leaves nothing behind (no half-written output, no
empty output folder)."""

from __future__ import annotations

import io
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest

from rho_track.cli import main
from rho_track.pipeline.localize import LocalizeResult

Case = Callable[[Path, Path, Path], list[str]]  # (tmp folder, a log, its result) -> argv


def _empty_osm(tmp: Path) -> str:
    p = tmp / "empty.osm"
    p.write_text("")
    return str(p)


def _a_file(tmp: Path) -> Path:
    f = tmp / "a_file"
    f.write_text("x")
    return f


CASES: dict[str, tuple[Case, str]] = {
    # outputs that cannot be written (a file where the folder must be)
    "localize into a file's folder": (
        lambda t, log, res: ["localize", str(log), "--osm", "helsinki", "--out",
                        str(_a_file(t) / "o.mcap")], "exists and is not a folder"),
    "rasterize into a file's folder": (
        lambda t, log, res: ["rasterize", "helsinki", "--out", str(_a_file(t) / "m.png")],
        "exists and is not a folder"),
    "report into a file's folder": (
        lambda t, log, res: ["report", str(res), "--out", str(_a_file(t) / "rep")],
        "exists and is not a folder"),
    "synth --seed -1": (
        lambda t, log, res: ["synth", "--osm", "helsinki", "--out", str(t / "s.mcap"),
                             "--seed", "-1"],
        "must be at least 0, got -1"),
    "rasterize a huge tile": (
        lambda t, log, res: ["rasterize", "helsinki", "--out", str(t / "m.png"), "--center", "0,0",
                        "--half-size", "1e9"], "at most 4096 m"),
    "localize --threads 0": (
        lambda t, log, res: ["localize", str(log), "--osm", "helsinki", "--out", str(t / "o.mcap"),
                        "--threads", "0"], "must be at least 1, got 0"),
    "train --threads 0": (
        lambda t, log, res: ["train", "--dataset", str(t), "--out", str(t / "run"),
                             "--threads", "0"],
        "must be at least 1, got 0"),
    "localize --out x.txt": (
        lambda t, log, res: ["localize", str(log), "--osm", "helsinki", "--out", str(t / "x.txt")],
        "a result is a .mcap file"),
    "a folder as a log": (
        lambda t, log, res: ["localize", str(t), "--osm", "helsinki", "--out", str(t / "o.mcap")],
        "a folder without .mcap files"),
    "demo --frames 0": (
        lambda t, log, res: ["demo", "--frames", "0", "--out", str(t / "demo")], "at least"),
    "demo --frames 1": (
        lambda t, log, res: ["demo", "--frames", "1", "--out", str(t / "demo")],
        "at least 2 (a sequence)"),
    "train --dataset /nope": (
        lambda t, log, res: ["train", "--dataset", str(t / "nope"), "--out", str(t / "run")],
        "not a synthetic dataset"),
    "report --osm empty.osm": (
        lambda t, log, res: ["report", str(res), "--out", str(t / "rep"), "--osm", _empty_osm(t)],
        "empty.osm"),
    "an unknown option": (
        lambda t, log, res: ["localize", str(log), "--osm", "helsinki", "--out", str(t / "o.mcap"),
                        "--filtr", "grid"], "unrecognized arguments: --filtr"),
    "a bad value": (
        lambda t, log, res: ["localize", str(log), "--osm", "helsinki", "--out", str(t / "o.mcap"),
                        "--filter", "kalman"], "invalid choice: 'kalman'"),
    "export of a log never localized": (
        lambda t, log, res: ["export", str(log), "--format", "tum", "--out", str(t / "t.tum")],
        "no /rho/pose"),
}  # fmt: skip


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_and_exit_2(
    name: str, tmp_path: Path, seq_log: Path, localized: LocalizeResult,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    make, what = CASES[name]
    work = tmp_path / "work"
    work.mkdir()
    argv = make(work, seq_log, localized.path)
    before = {p.relative_to(work) for p in work.rglob("*")}
    assert main(argv) == 2
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert "error:" in lines[0] and what in lines[0], lines[0]
    assert "Traceback" not in cap.err + cap.out
    after = {p.relative_to(work) for p in work.rglob("*")}
    assert after == before, f"left behind: {sorted(map(str, after - before))}"


def test_log_info_of_a_broken_mcap_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    (tmp_path / "x.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 5)
    assert main(["log-info", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rho-track: error: ") and "x.mcap" in err[0]
    assert "Traceback" not in err[0]


def test_a_folder_that_refuses_writes_is_one_line_before_any_work(
    tmp_path: Path, seq_log: Path, localized: LocalizeResult, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    """What a read-only folder does (EACCES on the temporary file; root ignores mode bits,
    so the refusal is simulated at mkstemp)."""

    def refuse(*args: object, **kwargs: object) -> tuple[int, str]:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    for argv in (
        ["localize", str(seq_log), "--osm", "helsinki", "--out", str(tmp_path / "o.mcap")],
        ["rasterize", "helsinki", "--out", str(tmp_path / "m.png")],
        ["report", str(localized.path), "--out", str(tmp_path / "rep")],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Permission denied" in err[0], err
    assert not list(tmp_path.rglob("*.mcap")) and not list(tmp_path.rglob("*.png"))


def test_an_internal_failure_is_one_line_exit_1(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import rho_track.cli.maps as maps

    def boom(args: object) -> int:
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(maps, "_map_info", boom)
    assert main(["map-info", "helsinki"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error (ZeroDivisionError" in err
    assert main(["-v", "map-info", "helsinki"]) == 1
    assert "Traceback" in capsys.readouterr().err  # -v shows it


def test_progress_is_lines_off_a_terminal_and_silent_when_asked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from rho_track import _progress

    buf = io.StringIO()
    bar = _progress.LineProgress(100, "localize", "frame", stream=buf, min_interval_s=0.0)
    for _ in range(100):
        bar.update(1)
    bar.close()
    out = buf.getvalue()
    assert "\r" not in out and out.count("\n") == 10  # every 10 %, the last at the close
    assert out.splitlines()[-1].startswith("localize: 100/100 frames (100 %)")
    monkeypatch.setenv("TQDM_DISABLE", "1")
    assert isinstance(_progress.progress_bar(10, "x"), _progress._Silent)
    monkeypatch.delenv("TQDM_DISABLE")
    _progress.set_quiet(True)
    try:
        assert isinstance(_progress.progress_bar(10, "x"), _progress._Silent)
    finally:
        _progress.set_quiet(False)
    assert isinstance(_progress.progress_bar(10, "x"), _progress.LineProgress)  # not a tty


def test_quiet_synth_prints_no_progress(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def argv(name: str) -> list[str]:
        return ["synth", "--osm", "helsinki", "--out", str(tmp_path / name), "--frames", "3",
                "--width", "128", "--height", "64"]  # fmt: skip

    assert main(["-q", *argv("s.mcap")]) == 0
    assert capsys.readouterr().err == ""
    assert main([*argv("t.mcap"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    assert main(argv("u.mcap")) == 0
    err = capsys.readouterr().err
    assert "synth: 3/3 frames (100 %)" in err and "\r" not in err


def test_numba_cache_goes_where_it_can_be_written(tmp_path: Path) -> None:
    from sequences.synth._kernels import cache_setting

    here = tmp_path / "pkg"
    ok = {here / "__pycache__"}
    assert cache_setting(here, "", lambda p: p in ok) == (True, "")
    tmp = Path(tempfile.gettempdir())
    cache, where = cache_setting(here, "", lambda p: p.parent == tmp)  # only the temp dir
    assert cache and Path(where).parent == tmp and "rho-track-numba-" in where
    assert cache_setting(here, "", lambda p: False) == (False, "")  # compile, do not cache
    assert cache_setting(here, "/mine", lambda p: True) == (True, "/mine")
