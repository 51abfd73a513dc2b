"""Pinhole training samples cut from rendered panoramas: their pixels and their labels
agree, the 120-degree front view is the SUM front view, batches mix the two kinds
without mixing them inside a batch, and a RHO model given one view scores it with its
pinhole branch alone."""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from rho_track.camera import pinhole_from_equirect, tilt_rays
from rho_track.errors import ConfigError
from rho_track.learn.data import SampleConfig, TrainingSamples
from rho_track.learn.samplers import MixedBatches
from rho_track.model import RhoModel, make_config
from rho_track.model.pof import log_softmax_volume
from sequences.synth import SynthConfig, TrajectoryConfig
from sequences.synth.dataset import DatasetConfig, build_dataset
from tests.sequences.synth.fixtures import grid_town

SMALL = {"view_width": 48, "view_height": 36, "tile_half_size_m": 16.0, "depth_max_m": 8.0,
         "num_rotations_train": 8, "num_rotations_eval": 8}  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("pin")
    traj = TrajectoryConfig(min_component_m=50.0)
    cfg = DatasetConfig(sequences=3, heldout_sequences=1, frames_per_sequence=3, width=256,
                        height=128, heldout_fraction=0.3, heldout_buffer_m=30.0,
                        synth=SynthConfig(trajectory=traj))  # fmt: skip
    return build_dataset(grid_town(tmp / "town.osm"), tmp / "ds", seed=2, config=cfg)


def _elevation_azimuth(d: np.ndarray) -> tuple[float, float]:
    x, y, z = d
    return math.degrees(math.atan2(-y, math.hypot(x, z))), math.degrees(math.atan2(x, z))


def test_tilt_rays_pitch_and_roll_by_hand() -> None:
    axis = np.array([0.0, 0.0, 1.0])
    el, az = _elevation_azimuth(tilt_rays(axis, 5.0, 0.0))
    assert el == pytest.approx(5.0) and az == pytest.approx(0.0)  # pitched up: the axis rises
    right = np.array([1.0, 0.0, 1.0])  # the middle of the right edge of a 90-degree view
    el, _ = _elevation_azimuth(tilt_rays(right, 0.0, 10.0))
    # rolled clockwise (seen from behind) by 10 deg: the right edge sinks by atan(sin 10 / ...)
    want = -math.degrees(
        math.atan2(math.sin(math.radians(10)), math.hypot(math.cos(math.radians(10)), 1.0))
    )
    assert el == pytest.approx(want)
    rays = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_allclose(np.linalg.norm(tilt_rays(rays, 3.0, -2.0), axis=-1),
                               np.linalg.norm(rays, axis=-1))  # a rotation  # fmt: skip


def test_front_pinhole_sample_at_120_deg_is_the_sum_front_view(dataset: Path) -> None:
    cfg = make_config("tiny", SMALL)
    base = SampleConfig("train", ("clean",), 8.0, seed=4, deterministic=True)
    pano = TrainingSamples(str(dataset), cfg, base)
    pin = TrainingSamples(str(dataset), cfg, SampleConfig(
        "train", ("clean",), 8.0, seed=4, deterministic=True, camera="pinhole",
        pinhole_hfov_deg=(120.0, 120.0), pinhole_yaw_deg=0.0, pinhole_tilt_deg=0.0))  # fmt: skip
    a, b = pano[1], pin[1]
    assert b["views"].shape == (1, 3, cfg.view_height, cfg.view_width)
    assert torch.equal(b["views"][0], a["views"][0]) and torch.allclose(b["K"][0], a["K"][0])
    assert torch.equal(a["map"], b["map"]) and torch.allclose(a["gt"], b["gt"])  # same prior


def test_a_pinhole_samples_label_is_the_direction_its_pixels_show(dataset: Path) -> None:
    cfg = make_config("tiny", SMALL)
    samples = TrainingSamples(str(dataset), cfg, SampleConfig(
        "train", ("clean",), 8.0, seed=5, camera="pinhole", pinhole_tilt_deg=0.0))  # fmt: skip
    heading = float(samples.split.poses[2][2])
    pano = np.asarray(samples.split.images[2, samples.ds.variations.index("clean")])
    hfovs, dyaws = [], []
    for epoch in range(4):
        samples.set_epoch(epoch)
        s = samples[2]
        f = float(s["K"][0, 0, 0])
        hfov = math.degrees(2 * math.atan(cfg.view_width / (2 * f)))
        dyaw = (float(s["gt"][2]) - heading + 180.0) % 360.0 - 180.0
        view, _ = pinhole_from_equirect(pano, (cfg.view_width, cfg.view_height), hfov, dyaw)
        assert torch.equal(s["views"][0], torch.from_numpy(view).permute(2, 0, 1))
        hfovs.append(hfov)
        dyaws.append(dyaw)
    assert all(60.0 <= h <= 120.0 for h in hfovs) and len({round(d) for d in dyaws}) == 4


def test_mixed_batches_are_each_of_one_kind_and_cover_every_index() -> None:
    mb = MixedBatches(list(range(40)), 4, 0.5, seed=3)
    kinds = []
    for epoch in (0, 1):
        mb.set_epoch(epoch)
        batches = list(mb)
        assert len(batches) == 10
        assert sorted(i for b in batches for i, _ in b) == list(range(40))
        for b in batches:
            assert len({k for _, k in b}) == 1
        kinds.append([b[0][1] for b in batches])
        assert batches == list(mb)  # a pure function of (seed, epoch)
    assert kinds[0] != kinds[1] and 5 <= sum(k == "pinhole" for k in kinds[0] + kinds[1]) <= 15
    assert all(b[0][1] == "panorama" for b in MixedBatches(list(range(8)), 4, 0.0, 1))
    fixed = MixedBatches([5, 1, 7], 2, 1.0, 1, shuffle=False, drop_last=False)
    assert list(fixed) == [[(5, "pinhole"), (1, "pinhole")], [(7, "pinhole")]]


def test_one_view_is_scored_by_the_pinhole_branch_alone() -> None:
    torch.manual_seed(0)
    cfg = make_config("tiny", SMALL)
    model = RhoModel(cfg).eval()
    g = torch.Generator().manual_seed(1)
    f = 0.5 * cfg.view_width / math.tan(math.radians(cfg.view_hfov_deg) / 2)
    K = torch.tensor([[f, 0, (cfg.view_width - 1) / 2], [0, f, (cfg.view_height - 1) / 2],
                      [0, 0, 1.0]]).expand(1, 3, 3, 3)  # fmt: skip
    views = torch.randint(0, 255, (1, 3, 3, cfg.view_height, cfg.view_width), generator=g)
    tile = torch.randint(0, 4, (1, 3, cfg.tile_size_px, cfg.tile_size_px), generator=g)
    with torch.no_grad():
        both = model({"views": views.byte(), "K": K, "map": tile})
        one = model({"views": views[:, :1].byte(), "K": K[:, :1], "map": tile})
    assert "scores_pano" in both and "scores_pano" not in one
    torch.testing.assert_close(one["log_probs"], log_softmax_volume(both["scores_pinhole"]))


def test_training_with_pinhole_batches_logs_each_kinds_validation(
    dataset: Path, tmp_path: Path
) -> None:
    import csv

    from rho_track.learn.train import TrainConfig, train

    over = tuple(f"{k}={v}" for k, v in SMALL.items())
    # batch 1, seed 1: the three validation batches are pinhole, pinhole, panorama
    cfg = TrainConfig(dataset=str(dataset), out=str(tmp_path / "run"), overrides=over,
                      batch_size=1, max_epochs=1, val_frames=None, pinhole_fraction=0.5,
                      threads=1, seed=1, max_offset_m=8.0)  # fmt: skip
    model_path = train(cfg)
    assert model_path.exists()
    # the export says how high the training cameras were (localize warns of others)
    from rho_track.model.checkpoint import load_checkpoint
    from sequences.synth import SynthDataset

    h = np.asarray(SynthDataset(dataset).split("train").camera_height)
    assert load_checkpoint(model_path)[1]["info"]["camera_heights_m"] == pytest.approx(
        [h.min(), h.max()], abs=0.006
    )
    rows = list(csv.DictReader(next((tmp_path / "run" / "logs").rglob("metrics.csv")).open()))
    val = [r for r in rows if r.get("val/loss")]
    last = {k: float(v) for k, v in val[-1].items() if v}
    assert last["val/loss_pano"] > 0 and last["val/loss_pinhole"] > 0
    # the mixed loss is the frame-weighted mean of the two kinds' (2 pinhole frames, 1 pano)
    mixed = (2 * last["val/loss_pinhole"] + last["val/loss_pano"]) / 3
    assert last["val/loss"] == pytest.approx(mixed, rel=1e-5)


def test_calibrating_each_camera_keeps_the_other_cameras_temperature(
    dataset: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``calibrate`` end to end on rendered frames: each camera's fit is the minimum of
    its own NLL over the temperature, written into the checkpoint beside the other
    camera's, which stays as it was (a checkpoint serves panoramas and pinhole logs); the
    pinhole fit of a checkpoint whose panoramas are uncalibrated warns."""
    from rho_track.learn.calibrate import _nll, calibrate
    from rho_track.learn.evaluate import predict
    from rho_track.model.checkpoint import load_checkpoint, save_checkpoint

    torch.manual_seed(0)  # tiles wide enough for the evaluation's 16 m offsets
    model = RhoModel(make_config("tiny", {**SMALL, "tile_half_size_m": 20.0})).eval()
    ck = save_checkpoint(tmp_path / "m.safetensors", model, 1.0)
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        calibrate(ck, str(dataset), tmp_path / "pin.safetensors", max_frames=3, camera="pinhole")
    # the relocalizer's thresholds on pinhole frames scale by the panoramas' temperature
    assert "panoramas' temperature is not calibrated" in caplog.text
    caplog.clear()
    pano = calibrate(ck, str(dataset), tmp_path / "pano.safetensors", max_frames=3)
    t_pano = pano["after"]["temperature"]
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        pin = calibrate(tmp_path / "pano.safetensors", str(dataset),
                        tmp_path / "both.safetensors", max_frames=6, camera="pinhole")  # fmt: skip
    assert "not calibrated" not in caplog.text
    t_pin = pin["after"]["temperature"]
    _, blob = load_checkpoint(tmp_path / "both.safetensors")
    assert blob["temperature"] == pytest.approx(t_pano)
    assert blob["temperature_pinhole"] == pytest.approx(t_pin)
    assert pin["frames"] == 6 and pano["frames"] == 3  # the val split holds 3 frames
    # the fit is the NLL's minimum: recomputed from the same frames, both neighbours are worse
    vols, gts = [], []
    for hfov in (60.0, 90.0, 120.0):
        for p in predict(model, str(dataset), "val", "clean", 1.0, 2, camera="pinhole",
                         hfov_deg=hfov):  # fmt: skip
            vols.append(p.log_probs.half())
            gts.append(p.gt_uvy)
    best = _nll(vols, gts, t_pin)
    assert best == pytest.approx(pin["after"]["nll"], rel=1e-5)
    assert best <= min(_nll(vols, gts, t_pin * 0.8), _nll(vols, gts, t_pin * 1.25))
    assert best <= pin["before"]["nll"] + 1e-6


def test_evaluate_tempers_pinhole_frames_with_the_pinhole_temperature(
    dataset: Path, tmp_path: Path
) -> None:
    """``evaluate --camera pinhole`` reads its frames out as ``localize`` does, with the
    checkpoint's pinhole temperature (the readout's sub-cell mean depends on it), and says
    which temperature it used; panoramas keep theirs."""
    from rho_track.learn.evaluate import evaluate, predict
    from rho_track.metrics import summarize
    from rho_track.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    model = RhoModel(make_config("tiny", {**SMALL, "tile_half_size_m": 20.0})).eval()
    ck = save_checkpoint(tmp_path / "m.safetensors", model, 0.05, temperature_pinhole=20.0)
    res = evaluate(ck, str(dataset), max_frames=3, progress=False, camera="pinhole")
    assert res["temperature"] == pytest.approx(20.0)
    assert evaluate(ck, str(dataset), max_frames=3, progress=False)["temperature"] == 0.05

    def recall(t: float) -> dict[str, float]:
        ps = list(predict(model, str(dataset), "val", "clean", t, 3, camera="pinhole"))
        return summarize(np.concatenate([p.est_xyyaw for p in ps]),
                         np.concatenate([p.gt_xyyaw for p in ps]))  # fmt: skip

    assert res["results"]["val"]["clean"] == pytest.approx(recall(20.0))
    # the two temperatures read the frames out differently: the check can fail
    assert recall(20.0) != pytest.approx(recall(0.05))


def test_evaluate_keeps_the_frames_of_a_camera_height(dataset: Path, tmp_path: Path) -> None:
    """``evaluate --camera-heights LO,HI``: exactly the frames whose camera is that high
    (here one of the two training sequences), read out as without the filter; a range
    no frame is in is a ConfigError (one line, exit 2)."""
    from rho_track.errors import ConfigError
    from rho_track.learn.evaluate import evaluate
    from rho_track.model.checkpoint import save_checkpoint
    from sequences.synth import SynthDataset

    torch.manual_seed(0)
    model = RhoModel(make_config("tiny", {**SMALL, "tile_half_size_m": 20.0})).eval()
    ck = save_checkpoint(tmp_path / "m.safetensors", model, 1.0)
    tr = SynthDataset(dataset).split("train")
    h, seq = np.asarray(tr.camera_height), np.asarray(tr.sequence)
    assert len(np.unique(h)) == 2  # two sequences, each at its own height
    lo = float(h.min())
    res = evaluate(ck, str(dataset), ("train",), progress=False, camera="pinhole",
                   camera_heights=(lo - 1e-3, lo + 1e-3))  # fmt: skip
    assert res["results"]["train"]["clean"]["frames"] == int(np.sum(seq == seq[h == lo][0]))
    assert res["camera_heights_m"] == pytest.approx([lo - 1e-3, lo + 1e-3])
    every = evaluate(ck, str(dataset), ("train",), progress=False, camera="pinhole",
                     camera_heights=(0.0, 9.0))  # fmt: skip
    assert every["results"]["train"]["clean"]["frames"] == len(h)
    with pytest.raises(ConfigError, match="no frame with its camera"):
        evaluate(ck, str(dataset), ("train",), progress=False, camera_heights=(0.5, 1.0))


def test_a_resumed_run_keeps_the_model_config_it_was_started_with(
    dataset: Path, tmp_path: Path
) -> None:
    """``--resume`` without the first sitting's ``--init-from``: the run goes on with its
    own config (the warm start's 'frame' normalization and BEV depth, not the preset's),
    and a ``--set`` that would change it is refused."""
    from rho_track.learn.train import TrainConfig, train
    from rho_track.model.checkpoint import load_checkpoint, save_checkpoint
    from rho_track.model.configs import config_to_dict

    torch.manual_seed(0)
    own = {**SMALL, "image_norm": "frame", "depth_max_m": 10.0}  # neither is the preset's
    start = RhoModel(make_config("tiny", own))
    init = save_checkpoint(tmp_path / "init.safetensors", start)
    run = TrainConfig(dataset=str(dataset), out=str(tmp_path / "run"), batch_size=1,
                      val_frames=None, threads=1, seed=1, max_offset_m=8.0,
                      pinhole_fraction=0.5)  # fmt: skip
    train(replace(run, max_epochs=1, init_from=str(init)))
    model_path = train(replace(run, max_epochs=2, resume=True))
    last = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)
    assert last["epoch"] == 1  # the second epoch ran, after the first sitting's
    assert last["hyper_parameters"]["model_config"] == config_to_dict(start.cfg)
    resumed, _ = load_checkpoint(model_path)
    assert config_to_dict(resumed.cfg) == config_to_dict(start.cfg)
    with pytest.raises(ConfigError, match=r"depth_max_m 10\.0 -> 16\.0"):
        train(replace(run, max_epochs=3, resume=True, overrides=("depth_max_m=16",)))
