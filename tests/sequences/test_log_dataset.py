"""``rho-track dataset``: logs with ground truth -> the training dataset format, which
``train --init`` fine-tunes on and ``evaluate`` reads; resumable, same bytes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rho_track.cli import main
from rho_track.errors import ConfigError
from rho_track.geo import LocalFrame, yaw_error
from rho_track.osm.map import load_map
from sequences import log_dataset, open_log
from sequences.log_dataset import LogDatasetConfig, _to_map, build_log_dataset
from sequences.synth import SynthConfig, write_synth_log
from sequences.synth.dataset_reader import SynthDataset

CFG = LogDatasetConfig(stride=2, width=256, height=128)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("logs")
    cfg = SynthConfig(width=256, height=128)
    return [write_synth_log("helsinki", d / f"s{k}.mcap", 5, seed=k, config=cfg) for k in (3, 4)]


def test_dataset_holds_the_logs_frames_in_the_map_frame(logs: list[Path], tmp_path: Path) -> None:
    out = build_log_dataset(logs, "helsinki", tmp_path / "ds", CFG)
    ds = SynthDataset(out)
    info = ds.info
    assert info["source"] == "logs" and ds.variations == ("clean",)
    assert sorted(s["split"] for s in info["sequences"]) == ["train", "val"]
    assert len(ds.split("heldout")) == 0
    osm = load_map("helsinki")
    for s in info["sequences"]:
        split = ds.split(s["split"])
        frames = [f for f in open_log(s["path"]) if f.ground_truth is not None][::2]
        assert s["rows"][1] - s["rows"][0] == len(frames) == 3  # 5 frames, stride 2
        meta = open_log(s["path"], decode_images=False).meta
        enu = LocalFrame(meta.origin_lat, meta.origin_lon)
        for r, f in zip(range(*s["rows"]), frames, strict=True):
            np.testing.assert_array_equal(split.images[r, 0], f.image)
            want = _to_map(enu, osm, f.ground_truth)
            np.testing.assert_allclose(split.poses[r], want, atol=1e-9)
            assert split.frame[r] == f.index and split.timestamp_ns[r] == f.timestamp_ns
    # the carry between frames: identity at the map's own origin; from a frame 0.01 deg
    # (1.11 km) north, y shifts by that distance and the heading barely changes
    pose = np.array([120.0, -40.0, 33.0])
    np.testing.assert_allclose(_to_map(osm.frame, osm, pose), pose, atol=1e-6)
    moved = _to_map(LocalFrame(osm.frame.origin_lat + 0.01, osm.frame.origin_lon), osm, pose)
    assert moved[1] - pose[1] == pytest.approx(1113.0, abs=5.0)
    assert moved[0] == pytest.approx(pose[0], abs=0.5) and yaw_error(moved[2], pose[2]) < 0.05


def test_an_interrupted_build_resumes_to_the_same_bytes(
    logs: list[Path], tmp_path: Path, monkeypatch
) -> None:
    ref = build_log_dataset(logs, "helsinki", tmp_path / "ref", CFG)
    real = log_dataset._write_log
    calls = []

    def dies_on_the_second(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(log_dataset, "_write_log", dies_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        build_log_dataset(logs, "helsinki", tmp_path / "ds", CFG)
    assert not (tmp_path / "ds").exists() and (tmp_path / "ds.partial").exists()
    monkeypatch.setattr(log_dataset, "_write_log", real)
    out = build_log_dataset(logs, "helsinki", tmp_path / "ds", CFG)
    for f in sorted(ref.rglob("*.npy")):
        assert (out / f.relative_to(ref)).read_bytes() == f.read_bytes(), f


def test_logs_that_cannot_be_trained_on(logs: list[Path], tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="at least 2 logs"):
        build_log_dataset(logs[:1], "helsinki", tmp_path / "a", CFG)
    with pytest.raises(ConfigError, match="W = 2 H"):
        LogDatasetConfig(width=300, height=100)


def test_dataset_then_fine_tune_then_evaluate(logs: list[Path], tmp_path: Path) -> None:
    ds = tmp_path / "ds"
    argv = ["dataset", "--logs", *map(str, logs), "--osm", "helsinki", "--out", str(ds),
            "--width", "256", "--height", "128"]  # fmt: skip
    assert main(argv) == 0
    run = tmp_path / "run"
    argv = ["train", "--dataset", str(ds), "--out", str(run), "--init", "shipped",
            "--max-steps", "2", "--batch-size", "2", "--val-frames", "2", "--threads", "1",
            "--accelerator", "cpu"]  # fmt: skip
    assert main(argv) == 0
    assert (run / "model.safetensors").exists()
    ev = tmp_path / "ev"
    argv = ["evaluate", "--checkpoint", str(run / "model.safetensors"), "--dataset", str(ds),
            "--splits", "val", "--max-frames", "3", "--out", str(ev)]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(next(ev.glob("*.json")).read_text())
    row = res["results"]["val"]["clean"]
    assert 0.0 <= row["PR@5m"] <= 100.0


@pytest.fixture(scope="module")
def pinhole_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from sequences.synth.render import PinholeCamera

    d = tmp_path_factory.mktemp("pinlogs")
    cam = PinholeCamera(width=320, height=240, hfov_deg=80.0, D=(-0.05, 0.01, 0.0, 0.0))
    cfg = SynthConfig(pinhole=cam)
    return [write_synth_log("helsinki", d / f"p{k}.mcap", 4, seed=k, config=cfg) for k in (5, 6)]


def test_pinhole_logs_make_a_dataset_to_fine_tune_and_evaluate_on(
    pinhole_logs: list[Path], tmp_path: Path
) -> None:
    """Rendered dashcam logs (distorted, 320 x 240) -> a pinhole dataset (undistorted,
    256 x 192, K per frame) -> samples of the stored frames -> ``train --init shipped-pinhole`` ->
    ``evaluate``; a dataset of both camera models is refused."""
    from rho_track.learn.data import SampleConfig, TrainingSamples
    from rho_track.model.checkpoint import load_checkpoint

    ds = tmp_path / "ds"
    assert main(["dataset", "--logs", *map(str, pinhole_logs), "--osm", "helsinki",
                 "--out", str(ds)]) == 0  # fmt: skip
    data = SynthDataset(ds)
    assert data.camera_model == "pinhole" and data.info["image"]["camera_model"] == "pinhole"
    split = data.split("train")
    assert split.images.shape[2:] == (192, 256, 3) and split.K is not None
    f0 = open_log(data.info["sequences"][0]["path"]).__iter__().__next__()
    assert f0.camera.K is not None
    # an undistorted frame keeps the focal length (scaled 256 / 320) and the image centre
    np.testing.assert_allclose(split.K[0][0, 0], f0.camera.K[0, 0] * 0.8, rtol=0.05)
    model, _ = load_checkpoint()
    s = TrainingSamples(str(ds), model.cfg, SampleConfig("train", ("clean",), 8.0, seed=1))[0]
    assert s["views"].shape == (1, 3, 96, 128) and s["K"].shape == (1, 3, 3)
    np.testing.assert_allclose(float(s["gt"][2]), float(split.poses[0][2]), atol=1e-4)
    run, ev = tmp_path / "run", tmp_path / "ev"
    assert main(["train", "--dataset", str(ds), "--out", str(run), "--init",
                 "shipped-pinhole", "--max-steps", "2", "--batch-size", "2", "--val-frames",
                 "2", "--threads", "1", "--accelerator", "cpu"]) == 0  # fmt: skip
    model_file = str(run / "model.safetensors")
    assert main(["evaluate", "--checkpoint", model_file, "--dataset", str(ds), "--splits",
                 "val", "--max-frames", "3", "--out", str(ev)]) == 0  # fmt: skip
    row = json.loads(next(ev.glob("*.json")).read_text())["results"]["val"]["clean"]
    assert 0.0 <= row["PR@5m"] <= 100.0
    logs = [write_synth_log("helsinki", tmp_path / "pano.mcap", 2, seed=7,
                            config=SynthConfig(width=128, height=64)), pinhole_logs[0]]  # fmt: skip
    with pytest.raises(ConfigError, match="one camera model"):
        build_log_dataset(logs, "helsinki", tmp_path / "mixed", CFG)
