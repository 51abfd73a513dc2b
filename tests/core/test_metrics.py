"""The paper's metrics on hand-made predictions: recalls computed by hand, the strict
"error < X" threshold, circular heading errors and the lateral / longitudinal split."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.metrics import pose_errors, recall, summarize


def test_recall_uses_the_strict_threshold() -> None:
    # errors exactly at 1, 3 and 5 m do not count as below them
    err = [0.0, 0.99, 1.0, 2.5, 3.0, 4.999, 5.0, 7.0]
    assert recall(err) == [25.0, 50.0, 75.0]


def test_recall_of_nothing_is_nan_and_missing_poses_are_failures() -> None:
    assert all(np.isnan(r) for r in recall([]))
    assert recall([0.5, np.nan, np.inf, 0.5]) == [50.0, 50.0, 50.0]


def test_summary_of_hand_made_predictions() -> None:
    # ground truth heading east (yaw 90) at the origin, and north (yaw 0) at (10, 10)
    gt = np.array([[0.0, 0.0, 90.0], [10.0, 10.0, 0.0], [0.0, 0.0, 359.0], [5.0, 5.0, 180.0]])
    est = np.array(
        [
            [2.0, 0.0, 92.0],  # 2 m along the heading (longitudinal), yaw off by 2 deg
            [10.0, 14.0, 0.5],  # 4 m along north = longitudinal; 0.5 deg
            [0.0, 0.5, 1.0],  # 0.5 m north while heading ~north; yaw 359 -> 1: 2 deg
            [11.0, 13.0, 10.0],  # 10 m away; 170 deg
        ]
    )
    e = pose_errors(est, gt)
    np.testing.assert_allclose(e["position_m"], [2.0, 4.0, 0.5, 10.0])
    np.testing.assert_allclose(e["yaw_deg"], [2.0, 0.5, 2.0, 170.0])
    np.testing.assert_allclose(
        e["longitudinal_m"], [2.0, 4.0, 0.5 * np.cos(np.radians(1)), 8.0], atol=1e-12
    )
    np.testing.assert_allclose(
        e["lateral_m"], [0.0, 0.0, 0.5 * np.sin(np.radians(1)), 6.0], atol=1e-12
    )
    # signed: the last estimate is 8 m north of a camera heading south, so behind it
    np.testing.assert_allclose(
        e["ahead_m"], [2.0, 4.0, 0.5 * np.cos(np.radians(1)), -8.0], atol=1e-12
    )
    s = summarize(est, gt)
    assert s["frames"] == 4
    assert (s["PR@1m"], s["PR@3m"], s["PR@5m"]) == (25.0, 50.0, 75.0)
    assert (s["OR@1deg"], s["OR@3deg"], s["OR@5deg"]) == (25.0, 75.0, 75.0)
    # lateral: 0, 0, 0.0087, 6 -> 75 / 75 / 75; longitudinal: 2, 4, 0.4999, 8 -> 25 / 50 / 75
    assert (s["LatR@1m"], s["LatR@3m"], s["LatR@5m"]) == (75.0, 75.0, 75.0)
    assert (s["LonR@1m"], s["LonR@3m"], s["LonR@5m"]) == (25.0, 50.0, 75.0)
    assert s["median_position_error_m"] == pytest.approx(3.0)
    assert s["ate_m"] == pytest.approx(np.sqrt((4 + 16 + 0.25 + 100) / 4))
