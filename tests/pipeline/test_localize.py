"""``rho_track.pipeline.localize`` on a short rendered held-out sequence with the shipped
checkpoint: output topics, the no-GPS / no-odometry / GPS-jump / off-map / NaN-fix /
undecodable paths, the grid and no-filter paths, several logs in worker processes."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from mcap.reader import make_reader

from rho_track.errors import ConfigError
from rho_track.geo import LocalFrame
from rho_track.model.checkpoint import shipped_checkpoint
from rho_track.pipeline.batch import localize_logs
from rho_track.pipeline.localize import LocalizeConfig, Localizer, LocalizeResult, localize
from rho_track.pipeline.relocalize import RelocalizeConfig
from rho_track.pipeline.report import read_result
from rho_track.pipeline.sequential import SequentialConfig
from sequences import Frame, LogWriter, open_log
from sequences.log.foxglove import location_fix_msg
from tests.conftest import FRAMES, rewrite, shift_gps, truth

TOPICS = [f"/rho/{k}/{t}" for t in ("per_frame", "filtered", "smoothed") for k in ("pose", "fix")]


def topic_times(path: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append(msg.log_time)
    return out


def errors(res: LocalizeResult, track: str) -> np.ndarray:
    r = read_result(res.path)
    d = r.tracks[track][:, :2] - r.truth[:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def test_output_topics_join_frames_one_to_one(localized: LocalizeResult, seq_log: Path) -> None:
    times = topic_times(localized.path)
    frames = times["/camera/image"]
    assert len(frames) == FRAMES
    for t in TOPICS:
        assert times[t] == frames, t
    for t in ("/gps", "/odom", "/ground_truth/pose"):  # input topics copied through
        assert times[t] == topic_times(seq_log)[t]
    assert len(times["/rho/log"]) == 1
    assert localized.counts["frames"] == FRAMES
    assert localized.counts["per_frame"] == localized.counts["filtered"] == FRAMES
    assert localized.counts["smoothed"] == FRAMES


def test_fixes_are_the_poses_in_wgs84(localized: LocalizeResult) -> None:
    meta = open_log(localized.path, decode_images=False).meta
    enu = LocalFrame(meta.origin_lat, meta.origin_lon)
    r = read_result(localized.path)
    with open(localized.path, "rb") as f:
        fixes = [
            LocationFix.FromString(m.data)
            for _, _, m in make_reader(f).iter_messages(topics=["/rho/fix/filtered"])
        ]
    xy = enu.to_enu_xy(
        np.array([x.latitude for x in fixes]), np.array([x.longitude for x in fixes])
    )
    np.testing.assert_allclose(xy, r.tracks["filtered"][:, :2], atol=1e-3)
    cov = np.array(fixes[0].position_covariance).reshape(3, 3)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def _strip(**fields: object):
    def edit(f: Frame) -> Frame:
        return dataclasses.replace(f, **fields)

    return edit


def test_auto_odometry_runs_visual_odometry_on_a_log_without_odom(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """``--odometry auto`` on a log without /odom runs visual odometry on its images: the
    result says so, carries VO's poses as its /odom, and counts every frame pair VO
    measured or could not. (How much it helps is measured in bench/bench_vo.py.)"""
    log = rewrite(seq_log, tmp_path / "noodom.mcap", _strip(odom=None))
    cfg = LocalizeConfig(odometry="auto")
    res = localize(log, "helsinki", tmp_path / "vo.mcap", cfg, checkpoint)
    out = open_log(res.path, decode_images=False)
    assert out.meta.extra["odometry_source"] == "visual_odometry"
    assert json.loads(out.meta.extra["localize"])["odometry"] == "vo"
    vo = read_result(res.path).summary["visual_odometry"]
    measured = vo.get("increments", 0)
    failed = sum(v for k, v in vo.items() if k not in ("first frame", "increments",
                 "side view used") and not k.startswith("turn reversed"))  # fmt: skip
    assert vo["first frame"] == 1 and measured + failed == FRAMES - 1 and measured > 0
    scale = read_result(res.path).summary["visual_odometry_scale"]  # each increment's source
    assert sum(v for k, v in scale.items() if k.startswith("scaled by ")) == measured
    assert res.counts.get("no_odometry", 0) == failed  # the frames VO left without one
    odom = [f.odom for f in out]
    assert sum(o is not None for o in odom) >= measured  # written as the result's /odom
    np.testing.assert_allclose(odom[0], 0.0, atol=1e-9)  # the chain starts at the origin


@pytest.mark.parametrize(
    ("height", "trained", "warned"),
    [(1.5, (2.0, 2.6), True), (3.2, (2.0, 2.6), True), (1.8, (2.0, 2.6), False),
     (2.85, (2.0, 2.6), False), (1.5, None, False), (float("nan"), (2.0, 2.6), False)],
)  # fmt: skip
def test_a_camera_unlike_the_training_cameras_is_named(
    height: float, trained: tuple[float, float] | None, warned: bool
) -> None:
    from rho_track.pipeline.localize import height_warning

    said = height_warning(height, trained)
    if not warned:
        assert said is None  # within a quarter metre of the training heights, or unknown
    else:
        assert said is not None and f"{height:.2f} m above" in said and "2.0-2.6 m up" in said


@pytest.mark.parametrize(
    ("info", "want"),
    [({"camera_heights_m": [2.0, 2.6]}, (2.0, 2.6)), ({}, None), ({"camera_heights_m": "2"}, None),
     ({"camera_heights_m": [2.6, 2.0]}, None), ({"camera_heights_m": ["a", 2]}, None),
     ({"camera_heights_m": [None, 2.0]}, None), ({"camera_heights_m": [1.0, float("nan")]}, None)],
)  # fmt: skip
def test_the_training_heights_of_a_checkpoint_are_read_as_data(
    info: dict, want: tuple[float, float] | None
) -> None:
    from rho_track.pipeline.localize import _trained_heights

    assert _trained_heights({"info": info}) == want


def test_localize_warns_of_a_camera_below_the_training_cameras(
    seq_log: Path, checkpoint: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A checkpoint whose training cameras were 3.0-3.5 m up, on a log 2.0-2.6 m up: the
    warning names the log and the heights, once; the shipped checkpoint says nothing."""
    from rho_track.model.checkpoint import load_checkpoint, save_checkpoint

    model, blob = load_checkpoint(checkpoint)
    high = save_checkpoint(tmp_path / "high.safetensors", model, blob["temperature"],
                           {**blob["info"], "camera_heights_m": [3.0, 3.5]},
                           blob["temperature_pinhole"])  # fmt: skip
    h = open_log(seq_log).meta.camera_height_m
    assert 2.0 <= h <= 2.6
    cfg = LocalizeConfig(filter="none", smooth="none")
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        localize(seq_log, "helsinki", tmp_path / "high.mcap", cfg, high)
    said = [m for m in caplog.messages if "training" in m or "trained on" in m]
    assert len(said) == 1 and "3.0-3.5 m up" in said[0] and f"{h:.2f} m above" in said[0]
    assert str(seq_log) in said[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        localize(seq_log, "helsinki", tmp_path / "shipped.mcap", cfg, checkpoint)
    assert not [m for m in caplog.messages if "trained on" in m]


def test_no_gps_with_an_initial_position_searches_near_it(
    seq_log: Path, checkpoint: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """No GPS, a rough prior 7 m off (``initial_xy``): the search is confined to the square
    within ``search.hint_radius_m`` of it; the frames are ``searching`` until it locks and
    its filter has settled, ``localized`` after, and every frame from the lock on is
    within 5 m."""
    log = rewrite(seq_log, tmp_path / "nogps.mcap", _strip(gps=None))
    start = truth(seq_log)[0, :2] + np.array([6.0, -4.0])
    cfg = LocalizeConfig(
        cache_dir=str(tmp_path / "cache"),
        tracking=SequentialConfig(initial_xy=(float(start[0]), float(start[1]))),
    )
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        res = localize(log, "helsinki", tmp_path / "out.mcap", cfg, checkpoint)
    assert res.counts["no_gps"] == FRAMES
    assert any("no GPS fix" in m for m in caplog.messages)
    lock = res.counts["localized_at_frame"]
    # 5: lock_frames in a row; a frame whose filter is still spread wider than
    # search.settled_sd_m right after the lock is reported searching too (``unsettled``)
    unsettled = res.counts.get("unsettled", 0)
    assert 5 <= lock <= 10 and unsettled <= 2 and res.counts["searching"] == lock + unsettled
    r = read_result(res.path)
    settled = lock + unsettled
    assert r.states == ["searching"] * settled + ["localized"] * (FRAMES - settled)
    assert np.all(errors(res, "filtered")[lock:] < 5.0)
    assert res.counts["filtered"] == FRAMES
    assert res.counts["per_frame"] == FRAMES - lock - 1  # none at the lock frame itself
    # the hint's square alone was encoded: its cached features are a small fraction of the
    # whole map's (15 MB for Helsinki)
    (cached,) = (tmp_path / "cache").glob("*.npy")
    assert cached.stat().st_size < 1_000_000


def test_no_odometry_uses_constant_velocity(
    seq_log: Path, checkpoint: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    log = rewrite(seq_log, tmp_path / "noodom.mcap", _strip(odom=None))
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        cfg = LocalizeConfig(odometry="none")  # the motion model alone (auto would run VO)
        res = localize(log, "helsinki", tmp_path / "out.mcap", cfg, checkpoint)
    assert res.counts["no_odometry"] == FRAMES
    assert res.counts["filtered"] == res.counts["smoothed"] == FRAMES
    assert any("no odometry" in m for m in caplog.messages)
    # the velocity model follows the camera: the filter is no worse than its own frames
    # (before it, a log without /odom left the particles at the first frame)
    pr5 = {k: 100 * np.mean(errors(res, k) < 5.0) for k in ("per_frame", "filtered")}
    assert pr5["filtered"] >= pr5["per_frame"] - 100 / FRAMES, pr5
    gt = truth(seq_log)
    drove = float(np.hypot(*(gt[-1, :2] - gt[0, :2])))
    assert drove > 40.0  # the camera drove away from frame 0
    # and the filter came along (it moved 45 of the camera's 57 m with the tiny_v2 epoch 1
    # model; 0 before the velocity model). Its end error is not bounded here: on this prefix
    # that model's volumes are 6-23 m off on 14 of 16 frames and pull the filter 15 m behind
    # and 17 m aside by frame 15 (the first model's: within 10 m); the 120-frame fault
    # benchmark (bench/README.md, "Faults") measures the no-odometry case.
    f = read_result(res.path).tracks["filtered"]
    assert float(np.hypot(*(f[-1, :2] - f[0, :2]))) > 0.6 * drove
    assert errors(res, "filtered")[-1] < 0.5 * drove


def test_gps_jump_of_100m_leaves_the_filter_on_track(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    meta = open_log(seq_log, decode_images=False).meta
    assert math.isclose(meta.origin_lat, 60.1716313, abs_tol=1e-6)  # the edit's ENU frame
    half = FRAMES // 2
    log = rewrite(seq_log, tmp_path / "jump.mcap", shift_gps(half, 100.0))
    res = localize(log, "helsinki", tmp_path / "out.mcap", LocalizeConfig(), checkpoint)
    pf, filt = errors(res, "per_frame")[half:], errors(res, "filtered")[half:]
    assert np.median(pf) > 50.0  # the per-frame tiles follow the jumped GPS
    assert np.median(filt) < 0.2 * np.median(pf)  # the filter's tiles follow its prediction


def test_frames_off_the_map_nan_fixes_and_bad_images_are_counted(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    far = shift_gps(0, 5000.0)

    def edit(f: Frame) -> Frame:
        return far(f) if f.index in (5, 6, 7) else f

    def raw(f: Frame, w: LogWriter) -> bool:
        if f.index in (2, 3):  # a NaN fix instead of the frame's fix
            t = f.timestamp_ns
            w.write_message("/gps", location_fix_msg(t, math.nan, math.nan, 0.0), t)
            w.write(dataclasses.replace(f, gps=None), image_bytes=f.extra["image_bytes"])
            return True
        if f.index == 9:
            w.write(f, image_bytes=b"\xff\xd8 not a jpeg")
            return True
        return False

    log = rewrite(seq_log, tmp_path / "bad.mcap", edit, raw)
    res = localize(log, "helsinki", tmp_path / "out.mcap", LocalizeConfig(), checkpoint)
    c = res.counts
    assert c["frames"] == FRAMES - 1
    assert c["undecodable"] == 1
    assert c["nan_fix"] == 2
    assert c["gps_off_map"] == 3
    assert c["filtered"] == c["per_frame"] == FRAMES - 1  # off-map fixes: the filter's tile


@pytest.mark.parametrize("kind", ["grid", "none"])
def test_grid_filter_and_no_filter(
    kind: str, seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    short = rewrite(seq_log, tmp_path / "short.mcap", lambda f: f)
    cfg = LocalizeConfig(filter=kind)
    res = localize(short, "helsinki", tmp_path / "out.mcap", cfg, checkpoint)
    times = topic_times(res.path)
    assert len(times["/rho/pose/per_frame"]) == FRAMES
    assert len(times["/rho/pose/smoothed"]) == FRAMES
    assert ("/rho/pose/filtered" in times) == (kind != "none")


def test_several_logs_in_two_workers_with_particles_and_likelihood(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    def first(n: int):
        def raw(f: Frame, w: LogWriter) -> bool:
            return f.index >= n  # drop the rest

        return raw

    a = rewrite(seq_log, tmp_path / "a.mcap", lambda f: f, first(4))
    b = rewrite(seq_log, tmp_path / "b.mcap", lambda f: f, first(5))
    cfg = LocalizeConfig(particles_topic=50, likelihood_topic=True, smooth="none")
    res = localize_logs([a, b], "helsinki", tmp_path / "out", cfg, checkpoint, workers=2)
    assert sorted(r.path.name for r in res) == ["a.rho.mcap", "b.rho.mcap"]
    for r, n in zip(sorted(res, key=lambda r: r.path.name), (4, 5), strict=True):
        times = topic_times(r.path)
        assert len(times["/rho/particles"]) == len(times["/rho/likelihood"]) == n
        assert "/rho/pose/smoothed" not in times


def test_ros2_input_is_localized_into_a_foxglove_log(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    from tests.sequences.log.fixtures import write_ros2_log

    reader = open_log(seq_log)
    frames = [f for f in reader if f.index < 5]
    ros = write_ros2_log(
        tmp_path / "ros.mcap", frames, reader.meta, [f.extra["image_bytes"] for f in frames]
    )
    assert open_log(ros).family == "ros2"
    res = localize(ros, "helsinki", tmp_path / "out.mcap", LocalizeConfig(), checkpoint)
    out = open_log(res.path, decode_images=False)
    assert out.family == "foxglove" and len(out) == 5
    assert len(topic_times(res.path)["/rho/pose/filtered"]) == 5
    np.testing.assert_allclose(
        read_result(res.path).truth, np.stack([f.ground_truth for f in frames]), atol=1e-9
    )


def _pinhole_log(seq_log: Path, out: Path, frames: int = 6) -> Path:
    """The first ``frames`` of ``seq_log`` as a 256 x 192, 90 deg pinhole log."""
    from rho_track.camera import pinhole_from_equirect
    from sequences import CameraInfo

    reader = open_log(seq_log)
    meta = dataclasses.replace(reader.meta, camera_model="pinhole")
    with LogWriter(out, meta) as w:
        for f in reader:
            if f.index >= frames:
                break
            assert f.image is not None
            view, K = pinhole_from_equirect(f.image, (256, 192), 90.0, 0.0)
            w.write(dataclasses.replace(f, image=view, camera=CameraInfo("pinhole", 256, 192, K)))
    return out


def test_pinhole_log_uses_the_pinhole_branch(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    pin = _pinhole_log(seq_log, tmp_path / "pin.mcap")
    res = localize(pin, "helsinki", tmp_path / "out.mcap", checkpoint=checkpoint)
    assert res.counts["per_frame"] == res.counts["filtered"] == 6
    assert "pinhole_without_calibration" not in res.counts


def _checkpoint_used(result: Path) -> Path:
    return Path(json.loads(open_log(result).meta.extra["localize"])["checkpoint"])


def test_each_log_gets_the_shipped_checkpoint_of_its_camera(
    seq_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One Localizer, no --checkpoint: the panorama log is matched by the panoramic
    checkpoint, the pinhole log by the pinhole one (here a copy under another name, as
    the package bundles one file for both today); with a checkpoint, both by it."""
    from rho_track.pipeline import localize as localize_module

    pin_ckpt = tmp_path / "pinhole.safetensors"
    pin_ckpt.write_bytes(shipped_checkpoint("pinhole").read_bytes())
    shipped = {"equirectangular": shipped_checkpoint(), "pinhole": pin_ckpt}
    monkeypatch.setattr(localize_module, "shipped_checkpoint", shipped.__getitem__)
    pin = _pinhole_log(seq_log, tmp_path / "pin.mcap", frames=2)
    cfg = LocalizeConfig(smooth="none")
    loc = Localizer("helsinki", cfg)
    used = {
        name: _checkpoint_used(loc.run(log, tmp_path / f"{name}.rho.mcap").path)
        for name, log in (("pano", seq_log), ("pin", pin))
    }
    assert used == {"pano": shipped_checkpoint(), "pin": pin_ckpt}
    mine = tmp_path / "mine.safetensors"
    mine.write_bytes(shipped_checkpoint().read_bytes())
    loc = Localizer("helsinki", cfg, mine)
    for name, log in (("pano", seq_log), ("pin", pin)):
        assert _checkpoint_used(loc.run(log, tmp_path / f"{name}-mine.rho.mcap").path) == mine
    with pytest.raises(ConfigError, match="no shipped checkpoint for camera model 'fisheye'"):
        shipped_checkpoint("fisheye")


def test_a_lasting_gps_offset_is_tested_on_the_images_and_rejected(
    seq_log: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """GPS 80 m off from frame 4 on: the gate rejects the fixes, the GPS tile's hypothesis
    runs beside the filter and loses on image evidence; the filter stays on the camera."""
    log = rewrite(seq_log, tmp_path / "jump.mcap", shift_gps(4, 80.0))
    cfg = LocalizeConfig(tracking=SequentialConfig(relocalize=RelocalizeConfig(after=2, frames=4)))
    res = localize(log, "helsinki", tmp_path / "out.mcap", cfg, checkpoint)
    assert res.counts["gps_gated"] >= FRAMES - 6
    assert res.counts["gps_hypotheses"] >= 1
    assert res.counts.get("relocalized", 0) == 0
    assert np.median(errors(res, "filtered")[4:]) < 10.0


@pytest.mark.parametrize(("track_scale", "ground"), [(True, False), (False, False), (True, True)])
def test_visual_odometry_takes_the_tracks_step_only_when_asked(track_scale: bool,
                                                               ground: bool) -> None:  # fmt: skip
    """Under ``--gps off`` VO has no GPS scale: with a scale from the ground it keeps that
    (the track's step is not asked for) and counts as odometry; else with
    ``vo.track_scale`` its increment gets the localized track's recent step (3 m here) and
    counts as odometry; without either it gets none and the frame says its odometry is
    unscaled (the filters move as without)."""
    from types import SimpleNamespace

    from rho_track.pipeline.localize import Localizer
    from sequences import CameraInfo
    from sequences.visual_odometry import VoConfig

    class FakeVo:
        cfg = VoConfig(track_scale=track_scale)
        has_gps_scale = False
        has_ground_scale = ground
        followed_step_m = 3.0

        def __init__(self) -> None:
            self.steps: list[float | None] = []
            self.last: SimpleNamespace | None = None

        def step(self, frame: Frame, step_m: float | None) -> np.ndarray:
            assert frame.gps is None  # VO never sees the fixes under --gps off
            self.steps.append(step_m)
            source = "given" if step_m else "ground" if ground else "prior"
            self.last = SimpleNamespace(scale_source=source)
            return np.array([step_m or (2.5 if ground else 1.0), 0.0, 0.0])

    vo = FakeVo()
    loc = SimpleNamespace(config=SimpleNamespace(tracking=SimpleNamespace(use_gps=False)))
    frame = Frame(0, 0, None, CameraInfo("equirectangular", 64, 32), None, None)
    out = Localizer._visual_odometry(loc, SimpleNamespace(vo=vo), frame)  # type: ignore[arg-type]
    given = track_scale and not ground
    assert vo.steps == [3.0 if given else None]
    assert out.extra.get("odom_unscaled", False) is not (given or ground)
    assert out.odom is not None and out.odom[0] == (3.0 if given else 2.5 if ground else 1.0)
