"""The model side of localize (rho_track.pipeline.volumes) and the grid tracker's moving window."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from filters import GridFilterConfig, VolumeLikelihood
from filters.trackers import GridTracker, GridTrackerConfig
from rho_track.model import RhoModel, make_config
from rho_track.osm.map import Tile
from rho_track.osm.raster import RasterGrid
from rho_track.pipeline.volumes import VolumeMatcher, position_covariance, readout_pose
from sequences import CameraInfo, Frame

GRID = RasterGrid(100.0, 200.0, 0.5, 40, 30)  # pixel (0, 0) centre at (100, 200)


def peaked(k: int, v: int, u: int, shape=(16, 30, 40)) -> np.ndarray:
    vol = np.full(shape, -30.0, np.float32)
    vol[k, v, u] = 0.0
    return vol - np.log(np.exp(vol.astype(np.float64)).sum()).astype(np.float32)


def test_readout_follows_the_volume_contract() -> None:
    pose = readout_pose(peaked(4, 10, 7), GRID)
    np.testing.assert_allclose(pose, [100.0 + 7 * 0.5, 200.0 - 10 * 0.5, 4 * 360 / 16], atol=1e-4)


def test_position_covariance_of_two_peaks() -> None:
    vol = np.full((4, 30, 40), -60.0, np.float32)
    vol[0, 10, 4] = vol[2, 10, 24] = 0.0  # 10 m apart in x, equal mass
    cov = position_covariance(vol, GRID, np.array([100.0 + 7.0, 195.0]))
    assert np.isclose(cov[0, 0], 25.0, rtol=1e-3) and abs(cov[0, 1]) < 1e-3
    assert cov[1, 1] < 0.1


def test_volumes_are_normalized_for_panoramas_and_pinholes() -> None:
    torch.manual_seed(0)
    model = RhoModel(make_config("tiny")).eval()
    rng = np.random.default_rng(0)
    vm = VolumeMatcher(model, temperature=2.0, num_rotations=16)
    raster = rng.integers(0, 4, (3, 48, 48)).astype(np.uint8)
    tile = Tile(raster, RasterGrid(0.0, 24.0, 0.5, 48, 48), (12.0, 12.0))
    pano = rng.integers(0, 255, (64, 128, 3), dtype=np.uint8)
    pin = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    K = np.array([[64.0, 0, 63.5], [0, 64.0, 47.5], [0, 0, 1]])
    for img, cam in ((pano, CameraInfo("equirectangular", 128, 64)),
                     (pin, CameraInfo("pinhole", 128, 96, K))):  # fmt: skip
        enc = vm.encode(Frame(0, 0, img, cam, None, None))
        assert enc is not None and enc.pinhole_only == (cam.model == "pinhole")
        vol = vm.volume(enc, tile)
        assert vol.shape == (16, 48, 48) and vol.dtype == np.float32
        assert abs(np.logaddexp.reduce(vol.astype(np.float64).ravel())) < 1e-4
    assert vm.encode(Frame(0, 0, pin, CameraInfo("pinhole", 128, 96), None, None)) is None


def test_grid_tracker_window_follows_the_estimate_without_moving_the_belief() -> None:
    gt = GridTracker(GridTrackerConfig(16.0, filter=GridFilterConfig(num_yaw_bins=16)))
    gt.initialize(None, (0.0, 0.0), np.eye(2) * 4.0)
    lik = VolumeLikelihood(peaked(0, 15, 20 + 14, (16, 30, 40)), RasterGrid(-10, 7.5, 0.5, 40, 30))
    est = gt.update(lik, None, None)  # the volume's peak is 7 m east: the window moves
    assert gt.gf is not None
    cx = gt.gf.region.x0 + (gt.gf.region.width - 1) / 2 * 0.5
    assert abs(cx - est.pose[0]) < 1.0 and est.pose[0] > 4.0
    after = gt.gf.estimate()
    np.testing.assert_allclose(after.pose[:2], est.pose[:2], atol=0.3)


def test_grid_tracker_takes_the_gps_course_on_its_yaw_bins() -> None:
    """Without odometry, a course measurement reweights the grid belief's yaw marginal by
    ``course_log_likelihood`` (the belief starts uniform in yaw: the marginal becomes it)."""
    from filters import course_log_likelihood

    gt = GridTracker(GridTrackerConfig(8.0, filter=GridFilterConfig(num_yaw_bins=16)))
    gt.initialize(None, (0.0, 0.0), np.eye(2) * 4.0)
    assert gt.gf is not None
    before = gt.gf.log_belief.copy()
    gt.predict(None, 1.0, None, (90.0, 20.0))
    lb = gt.gf.log_belief
    marg = np.logaddexp.reduce(lb.reshape(16, -1), axis=1)
    want = course_log_likelihood(np.arange(16) * 22.5, 90.0, 20.0)
    want -= np.logaddexp.reduce(want)
    np.testing.assert_allclose(marg, want, atol=1e-6)
    assert int(np.argmax(marg)) == 4  # 90 deg
    gt.gf.log_belief = before
    gt.predict(None, 1.0, None, None)  # no course: the yaw marginal stays flat
    marg = np.logaddexp.reduce(gt.gf.log_belief.reshape(16, -1), axis=1)
    np.testing.assert_allclose(marg, np.full(16, -np.log(16)), atol=1e-6)


def test_pinhole_frames_take_the_pinhole_temperature() -> None:
    """A pinhole frame's volume is tempered by ``temperature_pinhole``, a panorama's by
    ``temperature``: the same scores divided by each (log-softmax over the tile)."""
    torch.manual_seed(0)
    model = RhoModel(make_config("tiny")).eval()
    rng = np.random.default_rng(1)
    raster = rng.integers(0, 4, (3, 48, 48)).astype(np.uint8)
    tile = Tile(raster, RasterGrid(0.0, 24.0, 0.5, 48, 48), (12.0, 12.0))
    pin = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    pano = rng.integers(0, 255, (64, 128, 3), dtype=np.uint8)
    K = np.array([[64.0, 0, 63.5], [0, 64.0, 47.5], [0, 0, 1]])
    one = VolumeMatcher(model, temperature=1.0, num_rotations=16)
    both = VolumeMatcher(model, temperature=1.0, num_rotations=16, temperature_pinhole=4.0)
    for img, cam, t in ((pin, CameraInfo("pinhole", 128, 96, K), 4.0),
                        (pano, CameraInfo("equirectangular", 128, 64), 1.0)):  # fmt: skip
        frame = Frame(0, 0, img, cam, None, None)
        (v1, e1), (v4, e4) = (m.scored_volume(m.encode(frame), tile) for m in (one, both))
        lp = (v1.astype(np.float64) + e1) / t  # the scores, tempered
        np.testing.assert_allclose(v4, lp - np.logaddexp.reduce(lp.ravel()), atol=2e-4)
        assert e4 == pytest.approx(np.logaddexp.reduce(lp.ravel()), abs=1e-3)  # its evidence
