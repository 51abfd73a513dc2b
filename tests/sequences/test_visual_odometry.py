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


def test_a_coarse_turn_taken_backwards_is_reversed(
    town_scene: SynthScene, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The straight segment with the panorama's coarse turn forced 180 deg off (phase
    correlation taking the street behind for the street ahead): the forward crops'
    inliers at the turn 180 deg from it win, so every heading change stays near 0 and the
    reversals are counted; with the check off no pair is measured."""
    poses = [(3.0, 5.0 + 2.0 * k, 0.0) for k in range(6)]
    frames = _frames(town_scene, poses)
    real = VisualOdometry.panorama_yaw
    monkeypatch.setattr(VisualOdometry, "panorama_yaw",
                        staticmethod(lambda a, b: real(a, b) + 180.0))  # fmt: skip
    vo = VisualOdometry(VoConfig())
    out = [vo.step(f, step_m=2.0) for f in frames]
    assert vo.stats["turn reversed (the forward crops' inliers)"] == 5, vo.stats
    for a, b in itertools.pairwise(out):
        assert abs(yaw_difference(between(a, b)[2], 0.0)) < 1.0
    off = VisualOdometry(VoConfig(reverse_turn_check=False))  # the crops never overlap
    assert [off.step(f, step_m=2.0) is None for f in frames] == [False] + [True] * 5, off.stats


def test_standing_still_gives_no_increment(town_scene: SynthScene) -> None:
    """Two renders at one pose (sensor noise differs) have no parallax: no increment,
    counted; nor has a turn on the spot; a step forward afterwards is measured again."""
    poses = [(3.0, 20.0, 0.0), (3.0, 20.0, 0.0), (3.0, 20.0, 15.0), (3.0, 22.0, 15.0)]
    vo, out = _run(_frames(town_scene, poses), step_m=2.0)
    assert out[0] is not None and out[1] is None and out[2] is None
    failed = sum(v for k, v in vo.stats.items() if k not in ("first frame", "increments")
                 and not k.startswith("turn reversed"))  # fmt: skip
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


def _rays_between(pts: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays of points ``[N x 3]`` (camera a's frame) from camera a and from camera b
    (``X_b = R X_a + t``)."""
    xb = pts @ R.T + t
    return (pts / np.linalg.norm(pts, axis=1, keepdims=True),
            xb / np.linalg.norm(xb, axis=1, keepdims=True))  # fmt: skip


def test_ground_height_is_the_plane_under_the_camera() -> None:
    """Points on a ground plane 1.6 units below camera a, and fewer on a wall above it,
    seen from a camera 1 unit ahead and turned 5 deg: the height is the plane's (the walls
    are above it), in units of the translation, whatever its length; points too far to
    have parallax, or above the camera, do not count, and too few points give None."""
    from sequences.visual_odometry import ground_height

    rng = np.random.default_rng(3)
    yaw = np.radians(5.0)  # camera b turned right: its z axis rotated towards a's x
    R = np.array([[np.cos(yaw), 0.0, -np.sin(yaw)], [0.0, 1.0, 0.0],
                  [np.sin(yaw), 0.0, np.cos(yaw)]])  # fmt: skip
    centre_b = np.array([0.0, 0.0, 1.0])  # one unit ahead
    t = -R @ centre_b
    ground = np.c_[rng.uniform(-4, 4, 70), np.full(70, 1.6), rng.uniform(4, 12, 70)]
    wall = np.c_[np.full(30, 3.0), rng.uniform(-2.0, 1.2, 30), rng.uniform(4, 12, 30)]
    far = np.c_[rng.uniform(-4, 4, 40), np.full(40, 1.6), rng.uniform(400, 900, 40)]
    sky = np.c_[rng.uniform(-4, 4, 40), rng.uniform(-5, -1, 40), rng.uniform(4, 12, 40)]
    pts = np.vstack([ground, wall, far, sky])
    ra, rb = _rays_between(pts, R, t)
    assert ground_height(ra, rb, R, t) == pytest.approx(1.6, rel=1e-6)
    # the same scene with the translation twice as long: the plane is half as high
    ra2, rb2 = _rays_between(pts, R, 2.0 * t)
    assert ground_height(ra2, rb2, R, t) == pytest.approx(0.8, rel=1e-6)
    # far points and points above the camera alone: nothing to measure
    only = np.vstack([far, sky])
    assert ground_height(*_rays_between(only, R, t), R, t) is None
    assert ground_height(*_rays_between(ground[:5], R, t), R, t, min_points=8) is None


def test_without_gps_the_ground_scales_the_steps(tmp_path: Path) -> None:
    """A rendered walk (1024 x 512 panoramas of the Helsinki map, 3.5 m a frame, the
    camera 2.2 m above textured ground) with neither GPS nor a given step: from the third
    pair with enough ground points on the ground gives the scale, within 20 % of the true
    steps; without the log's camera height (or with ``ground_scale`` off), or at 512 x
    256, the steps stay at ``default_step_m``, and say so."""
    import dataclasses

    from rho_track.config import override
    from sequences.synth import SynthConfig, write_synth_log

    walk = override(SynthConfig(), {"trajectory.travel_modes": "walk",
                                    "trajectory.travel_weights": "1"})  # fmt: skip
    log = open_log(write_synth_log("helsinki", tmp_path / "walk.mcap", 16, seed=202, config=walk))
    frames = [dataclasses.replace(f, gps=None) for f in log]
    height = log.meta.camera_height_m

    def steps(vo: VisualOdometry) -> list[tuple[str, float, float]]:
        got: list[tuple[str, float, float]] = []
        vo.step(frames[0])
        for a, b in itertools.pairwise(frames):
            vo.step(b)
            if vo.last is not None and a.ground_truth is not None and b.ground_truth is not None:
                true = float(np.hypot(*(b.ground_truth[:2] - a.ground_truth[:2])))
                got.append((vo.last.scale_source,
                            float(np.hypot(vo.last.forward_m, vo.last.left_m)), true))  # fmt: skip
        return got

    got = steps(VisualOdometry(VoConfig(), camera_height_m=height))
    sources = [s for s, *_ in got]
    first = sources.index("ground")  # three pairs with enough ground points
    assert first >= 3 and set(sources[:first]) == {"prior"}, sources
    assert set(sources[first:]) == {"ground"} and len(sources) - first >= 6, sources
    assert np.median([d / t for _, d, t in got[first:]]) == pytest.approx(1.0, abs=0.2), got
    for vo in (VisualOdometry(VoConfig()), VisualOdometry(VoConfig(ground_scale=False), height)):
        assert {s for s, *_ in steps(vo)} == {"prior"}
        assert vo.last is not None and np.hypot(vo.last.forward_m, vo.last.left_m) == 1.0
    # the same frames at 512 x 256 (1.4 px per degree): too coarse for the ground, said so
    import cv2

    small = CameraInfo("equirectangular", 512, 256)
    frames = [
        dataclasses.replace(f, image=cv2.resize(f.image, (512, 256), interpolation=cv2.INTER_AREA),
                            camera=small)
        for f in frames if f.image is not None
    ]  # fmt: skip
    vo = VisualOdometry(VoConfig(), height)
    assert {s for s, *_ in steps(vo)} == {"prior"}
    assert vo.ground_step_m is None and vo.scale_stats["no ground: image too coarse"] >= 10
    assert vo.scale_stats["scaled by prior"] == vo.stats["increments"]
