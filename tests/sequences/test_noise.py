"""GPS and odometry noise: the statistics of long runs match the configured models."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.geo import between, yaw_difference
from sequences.noise import GpsNoise, OdomNoiseModel, gps_errors, odometry

SB, SW, TAU = 7.0, 2.5, 30.0


@pytest.fixture(scope="module")
def runs():
    """40 independent sequences of 3000 fixes at 1 Hz (100 correlation times each)."""
    model = GpsNoise(bias_sigma_m=(SB, SB), white_sigma_m=(SW, SW), bias_tau_s=TAU)
    t = (np.arange(3000) * 1e9).astype(np.int64)
    rng = np.random.default_rng(11)
    return [gps_errors(t, model, rng) for _ in range(40)]


def test_gps_bias_is_gauss_markov(runs) -> None:
    bias = np.concatenate([r.bias for r in runs])
    assert np.std(bias) == pytest.approx(SB, rel=0.06)
    # autocorrelation exp(-lag / tau): e^-1 at one correlation time, e^-2 at two
    for lag, want in ((30, np.exp(-1)), (60, np.exp(-2)), (1, np.exp(-1 / 30))):
        rho = np.mean(
            [np.corrcoef(r.bias[:-lag, k], r.bias[lag:, k])[0, 1] for r in runs for k in (0, 1)]
        )
        assert rho == pytest.approx(want, abs=0.05)


def test_gps_white_noise_and_outliers(runs) -> None:
    err = np.concatenate([r.errors for r in runs])
    bias = np.concatenate([r.bias for r in runs])
    out = np.concatenate([r.outlier for r in runs])
    white = (err - bias)[~out]
    assert np.std(white) == pytest.approx(SW, rel=0.03)
    assert abs(np.mean(white)) < 0.05
    assert out.mean() == pytest.approx(0.01, abs=0.002)
    jump = np.hypot(*(err - bias)[out].T)
    assert jump.min() > 30.0 - 4 * SW and jump.max() < 80.0 + 4 * SW
    cov = runs[0].covariance_enu
    assert cov[0, 0] == pytest.approx(SB**2 + SW**2) and cov[0, 1] == 0.0


def test_gps_draws_per_sequence_in_range() -> None:
    t = (np.arange(10) * 1e9).astype(np.int64)
    for seed in range(20):
        g = gps_errors(t, GpsNoise(), np.random.default_rng(seed))
        assert 5.0 <= g.bias_sigma_m <= 10.0 and 2.0 <= g.white_sigma_m <= 3.0


def test_odometry_scale_heading_and_drift() -> None:
    n = 2000
    step = np.array([3.0, 0.0, 0.0])
    gt = np.zeros((n, 3))
    for k in range(1, n):
        gt[k] = gt[k - 1] + [
            3.0 * np.sin(np.radians(gt[k - 1, 2])),
            3.0 * np.cos(np.radians(gt[k - 1, 2])),
            0.0,
        ]
        gt[k, 2] = (gt[k - 1, 2] + 0.5) % 360.0
    model = OdomNoiseModel(scale_error=(0.02, 0.02), heading_sigma_deg=(0.5, 0.5))
    o = odometry(gt, model, np.random.default_rng(2))
    true = between(gt[:-1], gt[1:])
    noisy = between(o.poses[:-1], o.poses[1:])
    np.testing.assert_allclose(noisy, o.increments, atol=1e-9)
    ratio = noisy[:, 0] / true[:, 0]
    assert abs(np.median(ratio) - 1.0) == pytest.approx(0.02, abs=0.002)
    assert np.std(yaw_difference(noisy[:, 2], true[:, 2])) == pytest.approx(0.5, rel=0.06)
    np.testing.assert_array_equal(o.poses[0], [0.0, 0.0, 0.0])
    assert step[0] == 3.0
    # integrated, so heading error is a random walk: it grows like sqrt(k)
    drift = np.abs(yaw_difference(o.poses[:, 2] - o.poses[0, 2], gt[:, 2] - gt[0, 2]))
    assert drift[-200:].mean() > 3 * drift[:200].mean()
