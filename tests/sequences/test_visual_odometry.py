"""Visual odometry (sequences.visual_odometry) on panoramas rendered at chosen poses in
the grid town: a straight segment, a 90-degree turn, a camera standing still; and the
``odometry`` command's log read back."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from rho_track.cli import main
from rho_track.geo import between, yaw_difference
from sequences import open_log
from sequences.frame import CameraInfo, Frame
from sequences.synth import SynthScene
from sequences.synth.render import render_panorama, sample_appearance
from sequences.visual_odometry import VisualOdometry, VoConfig

W, H = 1024, 512  # the resolution VO is specified at


def _frames(scene: SynthScene, poses: list[tuple[float, float, float]]) -> list[Frame]:
    app = sample_appearance(np.random.default_rng(1))
    out = []
    for i, pose in enumerate(poses):
        p = render_panorama(scene.world, pose, 1.6, app, np.random.default_rng(i), W, H)
        out.append(Frame(i, i * 10**9, p.image, CameraInfo("equirectangular", W, H), None,
                         None, np.array(pose)))  # fmt: skip
    return out


def _run(frames: list[Frame], step_m: float) -> tuple[VisualOdometry, list]:
    vo = VisualOdometry(VoConfig())
    return vo, [vo.step(f, step_m=step_m) for f in frames]


def test_straight_segment(town_scene: SynthScene) -> None:
    poses = [(3.0, 5.0 + 2.0 * k, 0.0) for k in range(8)]  # north along the x = 0 street
    vo, out = _run(_frames(town_scene, poses), step_m=2.0)
    assert vo.stats["increments"] == 7 and all(p is not None for p in out)
    assert abs(yaw_difference(out[-1][2], 0.0)) < 1.0  # deg over 14 m
    for a, b in itertools.pairwise(out):
        d = between(a, b)
        assert np.degrees(abs(np.arctan2(d[1], d[0]))) < 5.0  # straight ahead
        assert np.hypot(d[0], d[1]) == pytest.approx(2.0)  # the step given


def test_ninety_degree_turn(town_scene: SynthScene) -> None:
    """A right turn at the central junction: a quarter circle of radius 8 m, 9 deg per
    frame, heading north -> east."""
    th = np.radians(np.arange(0.0, 91.0, 9.0))
    poses = [(5.0 - 8.0 * np.cos(t), -5.0 + 8.0 * np.sin(t), float(np.degrees(t))) for t in th]
    frames = _frames(town_scene, poses)
    step = 8.0 * np.radians(9.0)  # the arc per frame
    vo, out = _run(frames, step_m=step)
    assert vo.stats["increments"] == len(poses) - 1
    assert abs(yaw_difference(out[-1][2], 90.0)) < 3.0
    for k in range(1, len(out)):  # each step's heading change, truth 9 deg
        assert abs(yaw_difference(between(out[k - 1], out[k])[2], 9.0)) < 1.5, k


def test_a_side_view_gives_the_direction_of_travel_forwards(town_scene: SynthScene) -> None:
    """The straight segment with the forward third of every panorama blanked (a wall, a
    blank sky): the forward crop finds no features, the side crops (+-120 deg) measure the
    motion, and the direction of travel turned into the body frame points ahead, as the
    camera went (the forward-motion prior applied in a side crop's own frame turned it
    backwards)."""
    poses = [(3.0, 5.0 + 2.0 * k, 0.0) for k in range(8)]
    frames = _frames(town_scene, poses)
    for f in frames:
        img = f.image.copy()
        img[:, W // 2 - W // 6 : W // 2 + W // 6] = 128  # yaw -60..60 deg: the forward crop
        f.image = img
    vo, out = _run(frames, step_m=2.0)
    assert vo.stats["side view used"] >= 5 and vo.stats["increments"] >= 5, vo.stats
    steps = [between(a, b) for a, b in itertools.pairwise(out) if a is not None and b is not None]
    assert len(steps) >= 5
    for d in steps:
        assert np.degrees(abs(np.arctan2(d[1], d[0]))) < 20.0, d  # ahead, not behind


def test_standing_still_gives_no_increment(town_scene: SynthScene) -> None:
    """Two renders at one pose (sensor noise differs) have no parallax: no increment,
    counted; nor has a turn on the spot; a step forward afterwards is measured again."""
    poses = [(3.0, 20.0, 0.0), (3.0, 20.0, 0.0), (3.0, 20.0, 15.0), (3.0, 22.0, 15.0)]
    vo, out = _run(_frames(town_scene, poses), step_m=2.0)
    assert out[0] is not None and out[1] is None and out[2] is None
    failed = sum(v for k, v in vo.stats.items() if k not in ("first frame", "increments"))
    assert failed == 2 and vo.stats["increments"] == 1
    # the reference stayed frame 0: the last increment spans the turn and the step
    assert out[3] is not None and abs(yaw_difference(out[3][2], 15.0)) < 1.5


def test_panorama_yaw_of_a_rolled_panorama() -> None:
    rng = np.random.default_rng(0)
    pano = (rng.random((128, 256)) * 255).astype(np.uint8)
    pano = np.asarray(np.repeat(np.repeat(pano, 4, 0), 4, 1))  # texture at several scales
    for turn in (30.0, -75.0, 170.0):
        shifted = np.roll(pano, -round(turn * pano.shape[1] / 360), axis=1)
        assert abs(VisualOdometry.panorama_yaw(pano, shifted) - turn) < 0.5


def test_odometry_command_round_trips(tmp_path: Path, town_scene: SynthScene) -> None:
    from sequences import LogWriter, SequenceMeta

    poses = [(3.0, 5.0 + 2.0 * k, 0.0) for k in range(5)]
    frames = _frames(town_scene, poses)
    src = tmp_path / "in.mcap"
    meta = SequenceMeta(60.17, 24.94, "equirectangular", 1.6, "synthetic", "vo")
    with LogWriter(src, meta, image_format="png") as w:  # lossless: VO sees the same pixels
        for f in frames:
            w.write(f)
    out = tmp_path / "out.mcap"
    assert main(["odometry", str(src), "--out", str(out)]) == 0
    r = open_log(out)
    assert r.meta.extra["odometry_source"] == "visual_odometry" and "vo" in r.meta.extra
    vo = VisualOdometry(VoConfig())
    want = [vo.step(f) for f in open_log(src)]
    got = [f.odom for f in r]
    for g, w_ in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w_, atol=1e-9)


def test_follow_gives_the_localized_tracks_step() -> None:
    """Without GPS, the positions a localizer reports scale VO: their median step once
    there are three, none after a frame that was not localized."""
    from sequences.visual_odometry import VisualOdometry

    vo = VisualOdometry()
    assert vo.followed_step_m is None and not vo.has_gps_scale
    for i, d in enumerate([0.0, 3.0, 6.2, 9.0]):
        vo.follow(np.array([d, 0.0]))
        assert vo.followed_step_m == (None if i < 3 else pytest.approx(3.0))
    vo.follow(np.array([12.5, 0.0]))
    assert vo.followed_step_m == pytest.approx(3.1)  # median of 3, 3.2, 2.8, 3.5
    vo.follow(None)  # searching again: no scale until three steps more
    assert vo.followed_step_m is None
