from __future__ import annotations

import numpy as np
import pytest

from filters import (
    GridFilter,
    GridFilterConfig,
    ParticleFilter,
    ParticleFilterConfig,
    VolumeLikelihood,
    simulate,
)
from rho_track.geo import compose, yaw_difference

K = 64


def test_prediction_moves_the_mean_by_the_increment() -> None:
    region = simulate.tile_grid((0.0, 0.0), 15.0)
    gf = GridFilter(region, GridFilterConfig(num_yaw_bins=K))
    start = np.array([-3.0, 1.0, 67.5])  # on a yaw bin centre
    gf.initialize(start[:2], np.diag([1.0, 1.0]))
    k = round(start[2] / (360 / K))
    lb = np.full_like(gf.log_belief, -np.inf)
    lb[k] = gf.log_belief[k]  # all mass at that heading
    gf.log_belief = lb - np.log(np.exp(lb).sum())
    delta = np.array([2.3, -0.4, 7.0])
    gf.predict(delta)
    est = gf.estimate()
    want = compose(start, delta)
    assert np.hypot(*(est.pose[:2] - want[:2])) < 0.05, (est.pose, want)
    assert abs(yaw_difference(est.pose[2], want[2])) < 0.2
    # the spread grows: position variance at least the prior's
    assert est.covariance[0, 0] + est.covariance[1, 1] >= 2.0 - 1e-6


def test_particle_filter_agrees_with_the_grid_filter() -> None:
    """The accuracy reference: same prior, same volumes, same odometry noise model; the
    particle filter's posterior mean stays within 0.5 m (and 2 deg) of the exact one."""
    rng = np.random.default_rng(11)
    n = 12
    truth = simulate.trajectory(n, rng, step_m=1.5, start=(-6.0, -4.0, 40.0))
    deltas = simulate.drifting_odometry(truth, rng)
    region = simulate.tile_grid((0.0, 0.0), 20.0)
    gps0, gps_cov = truth[0, :2] + np.array([1.5, -1.0]), np.diag([9.0, 9.0])
    vols = [
        simulate.frame_volume(
            region,
            K,
            truth[i],
            rng,
            meas_sd_m=0.8,
            sigma_m=2.5,
            sigma_deg=12.0,
            num_distractors=1,
            distractor_weight=0.3,
        )
        for i in range(n)
    ]
    liks = [VolumeLikelihood(v, region) for v in vols]
    gf = GridFilter(region, GridFilterConfig(num_yaw_bins=K))
    pf = ParticleFilter(
        ParticleFilterConfig(
            num_particles=30000,
            inject_fraction=0.0,
            inject_max=0.0,
            init_gps_sigma_m=0.0,
            odometry_scale_sigma=0.0,
            odometry_scale_walk=0.0,
        ),
        np.random.default_rng(12),
    )
    gf.initialize(gps0, gps_cov)
    pf.initialize(liks[0], gps0, gps_cov)
    worst_m, worst_deg = 0.0, 0.0
    for i in range(n):
        if i:
            gf.predict(deltas[i - 1])
            pf.predict(deltas[i - 1])
        g = gf.update(liks[i])
        pf.update(liks[i])
        p = pf.mean()
        worst_m = max(worst_m, float(np.hypot(*(g.pose[:2] - p.pose[:2]))))
        worst_deg = max(worst_deg, float(abs(yaw_difference(g.pose[2], p.pose[2]))))
        sd_g, sd_p = np.sqrt(np.diag(g.covariance)), np.sqrt(np.diag(p.covariance))
        np.testing.assert_allclose(sd_p[:2], sd_g[:2], rtol=0.35)
    assert worst_m < 0.5
    assert worst_deg < 2.0
    assert simulate.position_errors(gf.estimate().pose, truth[-1]) < 1.5


def test_grid_ignores_a_far_gps_outlier() -> None:
    region = simulate.tile_grid((0.0, 0.0), 10.0)
    gf = GridFilter(region, GridFilterConfig(num_yaw_bins=16))
    gf.initialize([0.0, 0.0], np.diag([4.0, 4.0]))
    lik = VolumeLikelihood(
        simulate.blob_volume(region, 16, [simulate.Blob((1.0, 1.0, 0.0), 1.0, 20.0)]), region
    )
    near = gf.update(lik).pose
    gf.update(gps_xy=[100.0, 0.0], gps_cov=np.diag([4.0, 4.0]))
    assert np.hypot(*(gf.estimate().pose[:2] - near[:2])) == pytest.approx(0.0, abs=1e-3)
