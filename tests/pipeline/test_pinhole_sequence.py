"""A rendered dashcam sequence on a map the models never saw. The checkpoint ``localize``
picks for a pinhole log (the pinhole-trained one) and the panoramic model with its pinhole
temperature: each filter is never worse than its inputs (the per-frame estimates and the
GPS fixes); the pinhole temperature is what makes it so for the panoramic model (PR@5m
per_frame 25.0, GPS 41.7, filtered 91.7; with the panoramas' temperature on its pinhole
frames, filtered 62.5); the pinhole model's frames are far better (per_frame 79.2,
filtered and smoothed 100)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest

from rho_track.model.checkpoint import load_checkpoint, save_checkpoint, shipped_checkpoint
from rho_track.pipeline.localize import LocalizeConfig, localize
from rho_track.pipeline.report import report
from sequences.synth import SynthConfig, write_synth_log
from sequences.synth.render import PinholeCamera
from sequences.synth.trajectory import TrajectoryConfig
from tests.conftest import rewrite

FRAMES = 24


@pytest.fixture(scope="module")
def dashcam_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(pinhole=PinholeCamera(width=320, height=240, hfov_deg=90.0),
                      trajectory=TrajectoryConfig(camera_height_m=(1.5, 1.5)))  # fmt: skip
    return write_synth_log("south_tyrol_small", tmp_path_factory.mktemp("dash") / "d.mcap",
                           FRAMES, seed=12, config=cfg)  # fmt: skip


def _recall(log: Path, out: Path, checkpoint: Path | None) -> dict[str, float]:
    res = localize(log, "south_tyrol_small", out / "r.rho.mcap", LocalizeConfig(), checkpoint)
    rep = report([res.path], out / "rep")
    return {k: rep[k]["PR@5m"] for k in ("per_frame", "filtered", "smoothed", "gps")}


def test_a_dashcam_sequence_is_filtered_no_worse_than_its_inputs(
    dashcam_log: Path, tmp_path: Path
) -> None:
    r = _recall(dashcam_log, tmp_path / "pin", shipped_checkpoint())
    assert r["filtered"] >= max(r["per_frame"], r["gps"]) - 1, r
    assert r["smoothed"] >= r["filtered"] - 1, r
    # the checkpoint localize picks for a pinhole log: trained on pinhole views
    r_pin = _recall(dashcam_log, tmp_path / "own", None)
    assert r_pin["filtered"] >= max(r_pin["per_frame"], r_pin["gps"]) - 1, r_pin
    assert r_pin["smoothed"] >= r_pin["filtered"] - 1, r_pin
    assert r_pin["per_frame"] >= r["per_frame"] + 25.0, (r_pin, r)
    # the same model with the panoramas' temperature on pinhole frames trusts them too much
    model, h = load_checkpoint()
    flat = save_checkpoint(tmp_path / "t.safetensors", model, h["temperature"], h["info"],
                           temperature_pinhole=h["temperature"])  # fmt: skip
    r_pano = _recall(dashcam_log, tmp_path / "pano", flat)
    assert r_pano["per_frame"] == r["per_frame"]  # the argmax does not depend on it
    assert r_pano["filtered"] < r["filtered"], (r_pano, r)


def test_without_odometry_the_smoothed_dashcam_is_no_worse_than_its_inputs(
    dashcam_log: Path, tmp_path: Path
) -> None:
    """The same dashcam with its odometry removed: the smoother's links are the filter's
    velocity, whose turn rate it hardly trusts (filters.factor_graph, Links without
    odometry). With the pinhole checkpoint smoothed PR@5m 100 against per_frame 75.0 and
    GPS 41.7; the panoramic model's: 54.2 against 25.0 and 41.7 (with the earlier 3 deg
    link on the turn: 12.5)."""
    log = rewrite(dashcam_log, tmp_path / "n.mcap", lambda f: dataclasses.replace(f, odom=None))
    r = _recall(log, tmp_path / "noodom", None)
    assert r["smoothed"] >= max(r["per_frame"], r["gps"]) - 1, r


def test_a_pinhole_log_warns_of_a_checkpoint_with_an_uncalibrated_temperature(
    dashcam_log: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """On pinhole frames the relocalization's thresholds scale by the panoramas'
    temperature over the pinhole one: a checkpoint whose info lacks either calibration is
    named once, with what is missing; the shipped pinhole checkpoint (both calibrated)
    says nothing."""
    from rho_track.pipeline.localize import calibration_warning

    model, h = load_checkpoint(shipped_checkpoint("pinhole"))
    info = {k: v for k, v in h["info"].items() if k != "calibration"}
    assert calibration_warning(h["info"]) is None
    said = calibration_warning(info)
    assert said is not None and "panoramas is not" in said and "pinhole frames" not in said
    none = calibration_warning({})
    assert none is not None and "panoramas and pinhole frames" in none
    half = save_checkpoint(tmp_path / "half.safetensors", model, h["temperature"], info,
                           temperature_pinhole=h["temperature_pinhole"])  # fmt: skip
    cfg = LocalizeConfig(filter="none", smooth="none")
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        localize(dashcam_log, "south_tyrol_small", tmp_path / "half.mcap", cfg, half)
    named = [m for m in caplog.messages if "not calibrated" in m]
    assert len(named) == 1 and str(dashcam_log) in named[0] and "half.safetensors" in named[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        localize(dashcam_log, "south_tyrol_small", tmp_path / "own.mcap", cfg, None)
    assert not [m for m in caplog.messages if "not calibrated" in m]
