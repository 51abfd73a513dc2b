"""A long log killed mid-way (``kill -9``) resumes from its last checkpoint and gives the
result of an uninterrupted run: the same poses, covariances and counts."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rho_track import statefile
from rho_track.pipeline.localize import LocalizeConfig, LocalizeResult, localize
from rho_track.pipeline.outputs import FrameOutputs
from rho_track.pipeline.results import read_result
from rho_track.pipeline.resume import (
    STATE,
    STATE_TYPES,
    ResumeState,
    resume_folder,
)

ROOT = Path(__file__).resolve().parents[2]
TRACKS = ("per_frame", "filtered", "smoothed")


def _same(a: Path, b: Path) -> None:
    ra, rb = read_result(a), read_result(b)
    np.testing.assert_array_equal(ra.timestamps_ns, rb.timestamps_ns)
    for k in TRACKS:
        np.testing.assert_array_equal(ra.tracks[k], rb.tracks[k])
        np.testing.assert_array_equal(ra.covariance[k], rb.covariance[k])
    ca, cb = ra.summary["counts"], rb.summary["counts"]
    assert ca == cb


def test_killed_and_resumed_log_equals_the_uninterrupted_run(
    seq_log: Path, checkpoint: Path, localized: LocalizeResult, tmp_path: Path
) -> None:
    out = tmp_path / "seq.rho.mcap"
    code = "import sys; from rho_track.cli import main; sys.exit(main(sys.argv[1:]))"
    argv = [sys.executable, "-c", code, "-q", "localize", str(seq_log), "--osm", "helsinki",
            "--out", str(out), "--checkpoint", str(checkpoint),
            "--set", "checkpoint_every=4"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(argv, cwd=ROOT, env=env)
    state = resume_folder(out) / STATE
    frames = 0
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < 300:
        try:
            frames = statefile.loads(state.read_bytes(), STATE_TYPES)["frames"]
        except (OSError, statefile.StateFileError, KeyError, TypeError):
            frames = 0
        if frames >= 8:
            proc.send_signal(signal.SIGKILL)  # kill -9, mid-log
            break
        time.sleep(0.05)
    proc.wait()
    if proc.returncode == 0:
        pytest.fail("the run finished before it could be killed")
    assert 8 <= frames < 16 and not out.exists()  # nothing under the final name
    res = localize(seq_log, "helsinki", out, LocalizeConfig(checkpoint_every=4), checkpoint)
    assert read_result(out).summary["resumed_from_frame"] == frames
    assert not resume_folder(out).exists()  # removed once the result is written
    _same(localized.path, res.path)  # the fixture: an uninterrupted run, default settings


def test_a_checkpoint_of_another_run_is_not_resumed(
    seq_log: Path, checkpoint: Path, localized: LocalizeResult, tmp_path: Path
) -> None:
    out = tmp_path / "seq.rho.mcap"
    folder = resume_folder(out)
    folder.mkdir()
    (folder / STATE).write_bytes(statefile.dumps({"key": "another run", "frames": 8}))
    localize(seq_log, "helsinki", out, LocalizeConfig(), checkpoint)
    r = read_result(out)
    assert "resumed_from_frame" not in r.summary
    _same(localized.path, out)


class _Planted:
    """A pickle that runs a shell command when it is unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def _planted_tree(marker: Path) -> bytes:
    """A state file whose tree names a class outside the allow-list (``os.system``'s)."""
    import io
    import json

    tree = {"$id": 0, "$obj": "posix.system", "state": f"touch {marker}"}
    buf = io.BytesIO()
    np.savez(buf, __tree__=np.frombuffer(json.dumps(tree).encode(), np.uint8))
    return buf.getvalue()


@pytest.mark.parametrize("planted", ["pickle", "foreign class"])
def test_a_planted_resume_state_is_refused_never_run(
    seq_log: Path, checkpoint: Path, localized: LocalizeResult, tmp_path: Path, planted: str
) -> None:
    """A state file planted beside the output is refused and the log is localized from the
    start, with the uninterrupted result; its code never runs."""
    out = tmp_path / "seq.rho.mcap"
    marker = tmp_path / "pwned"
    folder = resume_folder(out)
    folder.mkdir()
    evil = pickle.dumps(_Planted(marker)) if planted == "pickle" else _planted_tree(marker)
    (folder / STATE).write_bytes(evil)
    with pytest.raises(statefile.StateFileError):  # what the loader makes of the file
        statefile.loads(evil, STATE_TYPES)
    localize(seq_log, "helsinki", out, LocalizeConfig(), checkpoint)
    assert not marker.exists()
    assert "resumed_from_frame" not in read_result(out).summary
    _same(localized.path, out)


def test_planted_frames_under_a_genuine_state_are_refused(tmp_path: Path) -> None:
    """The state of this very run, but a pickle in its frames file: refused, not run."""
    marker = tmp_path / "pwned"
    evil = pickle.dumps(_Planted(marker))
    ckpt = ResumeState(tmp_path / "seq.rho.mcap", "this run", every=4)
    ckpt.open()
    ckpt.append(FrameOutputs(odom=np.array([1.0, 2.0, 3.0])))
    ckpt.save({"estimator": {}})
    ckpt.close(done=False)
    again = ResumeState(tmp_path / "seq.rho.mcap", "this run", every=4)
    assert again.load() is not None and len(again.replay) == 1  # the genuine files resume
    state = statefile.loads((ckpt.folder / STATE).read_bytes(), STATE_TYPES)
    state["frames_bytes"] = 8 + len(evil)
    (ckpt.folder / STATE).write_bytes(statefile.dumps(state, STATE_TYPES))
    (ckpt.folder / "frames.bin").write_bytes(len(evil).to_bytes(8, "little") + evil)
    planted = ResumeState(tmp_path / "seq.rho.mcap", "this run", every=4)
    assert planted.load() is None and planted.replay == []
    assert not marker.exists()


def test_a_state_that_cannot_be_stored_stops_checkpointing_not_the_run(tmp_path: Path) -> None:
    class Unlisted:
        pass

    ckpt = ResumeState(tmp_path / "seq.rho.mcap", "this run", every=1)
    ckpt.open()
    ckpt.append(FrameOutputs())
    assert ckpt.due()
    ckpt.save({"estimator": Unlisted()})
    assert not ckpt.due() and not (ckpt.folder / STATE).exists()
    ckpt.close(done=False)
