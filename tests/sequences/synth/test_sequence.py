"""Synthetic logs: the docs/ARCHITECTURE.md, Sequence logs contract, noise in the metadata,
same seed same
bytes, and the ``rho-track synth`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rho_track.cli import main
from sequences import open_log
from sequences.synth import SynthConfig, SynthDataset, write_synth_log
from tests.sequences.synth.fixtures import ORIGIN

SMALL = SynthConfig(width=128, height=64)


def test_log_contract_and_reproducible_bytes(town_osm: Path, tmp_path: Path) -> None:
    a = write_synth_log(town_osm, tmp_path / "a.mcap", 4, seed=3, config=SMALL)
    b = write_synth_log(town_osm, tmp_path / "b.mcap", 4, seed=3, config=SMALL)
    c = write_synth_log(town_osm, tmp_path / "c.mcap", 4, seed=4, config=SMALL)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    log = open_log(a)
    frames = list(log)
    assert len(frames) == 4
    meta = log.meta
    assert meta.source == "synthetic" and meta.camera_model == "equirectangular"
    assert 2.0 <= meta.camera_height_m <= 2.6
    noise = json.loads(meta.extra["noise"])
    assert noise["gps"]["bias_tau_s"] == 30.0 and 5.0 <= noise["gps"]["bias_sigma_m"] <= 10.0
    assert 0.01 <= abs(noise["odom"]["scale_error"]) <= 0.03
    synth = json.loads(meta.extra["synth"])
    assert synth["seed"] == 3 and synth["variation"] == "clean"
    for f in frames:
        assert f.image is not None and f.image.shape == (64, 128, 3)
        assert f.ground_truth is not None and f.odom is not None and f.gps is not None
        err = np.hypot(f.gps.xy[0] - f.ground_truth[0], f.gps.xy[1] - f.ground_truth[1])
        assert err < 120.0
    assert np.all(np.diff([f.timestamp_ns for f in frames]) > 0)
    # the log's origin is the map's, so GT poses are in the map frame
    assert abs(meta.origin_lat - ORIGIN[0]) < 1e-3


def test_cli_synth(town_osm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "log.mcap"
    argv = ["synth", "--osm", str(town_osm), "--out", str(out), "--frames", "3"]
    rc = main([*argv, "--seed", "1", "--variation", "rain", "--width", "64", "--height", "32"])
    assert rc == 0 and out.exists()
    assert "wrote" in capsys.readouterr().out
    log = open_log(out)
    assert len(log) == 3
    assert json.loads(log.meta.extra["synth"])["variation"] == "rain"
    assert main(["synth", "--osm", str(tmp_path / "none.osm"), "--out", str(out)]) == 2
    assert main([*argv, "--frames", "0"]) == 2
    assert main([*argv, "--variation", "hail"]) == 2  # argparse's choice error, one line


def test_cli_synth_dataset(town_osm: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    argv = ["synth-dataset", "--osm", str(town_osm), "--out", str(out), "--sequences", "2"]
    argv += ["--heldout", "0", "--frames", "2", "--width", "32", "--height", "16"]
    argv += ["--variations", "clean,fog"]
    assert main(argv) == 0
    ds = SynthDataset(out)
    assert ds.variations == ("clean", "fog")
    assert len(ds.split("train")) + len(ds.split("val")) == 4 and len(ds.split("heldout")) == 0
    assert main([*argv[:5], "--sequences", "1"]) == 2
    # the camera height range of the rendered sequences (a pinhole model's dashcams)
    low = tmp_path / "low"
    assert main([*argv[:4], str(low), *argv[5:], "--camera-heights", "1.2,1.4"]) == 0
    h = np.concatenate([SynthDataset(low).split(s).camera_height for s in ("train", "val")])
    assert len(h) == 4 and np.all((h >= 1.2) & (h <= 1.4)) and len(np.unique(h)) == 2
    one = tmp_path / "one"
    assert main([*argv[:4], str(one), *argv[5:], "--camera-heights", "1.5"]) == 0
    assert np.allclose(SynthDataset(one).split("val").camera_height, 1.5)
    for bad in ("1.6,1.2", "0.1", "x"):
        assert main([*argv[:4], str(tmp_path / "bad"), *argv[5:], "--camera-heights", bad]) == 2


def test_cli_synth_pinhole_writes_a_pinhole_log(town_osm: Path, tmp_path: Path) -> None:
    """``synth --camera pinhole``: the frames are the camera's (size, K from the FoV, D), the
    log has the calibration topic and the metadata of a pinhole log, the camera height
    is the one asked for; a bad camera is one line and exit 2."""
    out = tmp_path / "pin.mcap"
    argv = ["synth", "--osm", str(town_osm), "--out", str(out), "--frames", "2", "--camera",
            "pinhole", "--width", "160", "--height", "120", "--hfov", "60", "--pitch", "2",
            "--distortion=-0.1,0.01,0,0", "--camera-height", "1.5"]  # fmt: skip
    assert main(argv) == 0
    log = open_log(out)
    assert log.meta.camera_model == "pinhole" and log.meta.camera_height_m == 1.5
    assert log.has_role("calibration")
    synth = json.loads(log.meta.extra["synth"])
    assert synth["pinhole"]["hfov_deg"] == 60.0 and synth["pinhole"]["pitch_deg"] == 2.0
    f = next(iter(log))
    assert f.image is not None and f.image.shape == (120, 160, 3)
    assert f.camera.model == "pinhole" and f.camera.K is not None
    np.testing.assert_allclose(f.camera.K[0, 0], 80.0 / np.tan(np.radians(30.0)))
    assert tuple(f.camera.D)[:2] == (-0.1, 0.01)
    assert main([*argv[:-2], "--camera-height", "9"]) == 2
    assert main([*argv, "--hfov", "170"]) == 2
    assert main([*argv, "--distortion", "a,b"]) == 2
