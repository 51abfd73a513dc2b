"""evo's APE / RPE on SE(2) tracks against errors computed by hand with rho_track.geo, the
alignment, the GPS (position-only) case, and the NEES consistency check."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.geo import between, compose, wrap_yaw, yaw_error
from rho_track.pipeline.trajectory_metrics import (
    consistency,
    join,
    nees,
    se2_trajectory,
    track_errors,
)


def _tracks(n: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    gt = np.zeros((n, 3))
    gt[0] = (10.0, -5.0, 30.0)
    for i in range(1, n):
        gt[i] = compose(gt[i - 1], (2.0 + rng.normal(0, 0.2), rng.normal(0, 0.1),
                                    rng.normal(0, 4.0)))  # fmt: skip
    est = gt + np.column_stack([rng.normal(0, 0.8, (n, 2)), rng.normal(0, 2.0, n)])
    est[:, 2] = wrap_yaw(est[:, 2])
    t = (1_700_000_000 + np.arange(n) * 0.5) * 1e9
    return gt, est, t.astype(np.int64)


def test_ape_and_rpe_agree_with_hand_computed_se2_errors() -> None:
    gt, est, t = _tracks()
    est[[4, 5, 30]] = np.nan  # gaps: left out, their sides joined
    ok = np.isfinite(est).all(axis=1)
    e = track_errors(est, gt, t).statistics()
    assert e["frames"] == ok.sum()
    pos = np.hypot(*(est[ok, :2] - gt[ok, :2]).T)
    assert e["ape_translation_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(pos**2)), rel=1e-9)
    assert e["ape_translation_m"]["median"] == pytest.approx(np.median(pos), rel=1e-9)
    yaw = yaw_error(est[ok, 2], gt[ok, 2])
    assert e["ape_rotation_deg"]["rmse"] == pytest.approx(np.sqrt(np.mean(yaw**2)), rel=1e-6)
    # per frame: the relative motion between consecutive estimated frames
    g, s = gt[ok], est[ok]
    rel_g = np.array([between(g[i], g[i + 1]) for i in range(len(g) - 1)])
    rel_s = np.array([between(s[i], s[i + 1]) for i in range(len(s) - 1)])
    d = np.hypot(*(rel_s[:, :2] - rel_g[:, :2]).T)
    assert e["rpe_frame_translation_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(d**2)), rel=1e-6)
    r = np.abs(wrap_yaw(rel_s[:, 2] - rel_g[:, 2] + 180.0) - 180.0)
    assert e["rpe_frame_rotation_deg"]["mean"] == pytest.approx(np.mean(r), rel=1e-6)
    # per 10 m along the truth: ~5 frames of 2 m apart
    assert e["rpe_10m_translation_m"] is not None and e["rpe_10m_translation_m"]["rmse"] > 0


def test_alignment_removes_a_rigid_offset() -> None:
    gt, _, t = _tracks(seed=1)
    moved = np.array([compose((25.0, -40.0, 80.0), between((0.0, 0.0, 90.0), p)) for p in gt])
    plain = track_errors(moved, gt, t).statistics()
    aligned = track_errors(moved, gt, t, align=True).statistics()
    assert plain["ape_translation_m"]["rmse"] > 20.0
    assert aligned["ape_translation_m"]["rmse"] < 1e-6 and aligned["aligned"]
    assert aligned["ape_rotation_deg"]["max"] < 1e-4
    # relative errors do not see a rigid offset at all
    assert plain["rpe_frame_translation_m"]["max"] < 1e-6


def test_gps_track_is_scored_on_positions_alone() -> None:
    gt, est, t = _tracks(seed=2)
    gps = est.copy()
    gps[:, 2] = np.nan  # fixes have no heading
    e = track_errors(gps, gt, t, position_only=True).statistics()
    assert e["ape_rotation_deg"] is None and e["rpe_frame_rotation_deg"] is None
    pos = np.hypot(*(gps[:, :2] - gt[:, :2]).T)
    assert e["ape_translation_m"]["max"] == pytest.approx(pos.max(), rel=1e-9)
    dd = np.diff(gps[:, :2], axis=0) - np.diff(gt[:, :2], axis=0)
    assert e["rpe_frame_translation_m"]["rmse"] == pytest.approx(
        np.sqrt(np.mean(np.sum(dd**2, axis=1))), rel=1e-9
    )


def test_join_is_the_statistics_of_all_pairs() -> None:
    gt, est, t = _tracks(seed=3)
    a = track_errors(est[:30], gt[:30], t[:30])
    b = track_errors(est[30:], gt[30:], t[30:])
    j = join([a, b]).statistics()
    allpos = np.hypot(*(est[:, :2] - gt[:, :2]).T)
    assert j["frames"] == 60
    assert j["ape_translation_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(allpos**2)), rel=1e-9)


def test_se2_trajectory_orientation_is_the_heading() -> None:
    traj = se2_trajectory(np.array([0, 10**9]), np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 90.0]]))
    se3 = traj.poses_se3
    np.testing.assert_allclose(se3[0][:3, 0], [0.0, 1.0, 0.0], atol=1e-12)  # heading north
    np.testing.assert_allclose(se3[1][:3, 0], [1.0, 0.0, 0.0], atol=1e-12)  # heading east
    np.testing.assert_allclose(traj.timestamps, [0.0, 1.0])


def test_nees_by_hand_and_calibrated_gaussian_errors() -> None:
    cov = np.array([[[4.0, 0.0], [0.0, 1.0]]])
    assert nees(np.array([[2.0, 1.0]]), np.zeros((1, 2)), cov)[0] == pytest.approx(2.0)
    assert np.isnan(nees(np.array([[1.0, 1.0]]), np.zeros((1, 2)), np.full((1, 2, 2), np.nan)))[0]
    rng = np.random.default_rng(4)
    n = 4000
    a = rng.uniform(0.5, 5.0, n)
    rho = rng.uniform(-0.8, 0.8, n)
    c = np.stack(
        [
            np.stack(
                [
                    a**2,
                    rho * a,
                ],
                -1,
            ),
            np.stack([rho * a, np.ones(n)], -1),
        ],
        1,
    )
    e = np.stack([rng.multivariate_normal(np.zeros(2), ci) for ci in c])
    s = consistency(nees(e, np.zeros((n, 2)), c))
    assert s is not None and s["frames"] == n
    assert s["inside_95_ellipse_percent"] == pytest.approx(95.0, abs=1.5)
    assert s["mean_nees"] == pytest.approx(2.0, abs=0.15)
    over = consistency(nees(3.0 * e, np.zeros((n, 2)), c))  # errors 3x the stated sigma
    assert over is not None and over["inside_95_ellipse_percent"] < 60 and over["mean_nees"] > 15
