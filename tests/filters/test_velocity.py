"""The constant-velocity motion model, the GPS gate and the unnormalized volume score."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from filters import Estimate, LikelihoodConfig, VolumeLikelihood, simulate
from filters.estimates import gps_nis
from filters.motion import VelocityNoise, initial_velocities, propagate_velocity
from rho_track.geo import between, compose, yaw_difference

QUIET = VelocityNoise(
    sigma_speed_rel=0.0, sigma_speed_abs_mps=0.0, sigma_turn_dps=0.0, sigma_forward_m=0.0,
    sigma_forward_rel=0.0, sigma_left_m=0.0, sigma_yaw_deg=0.0, turn_around_rate_hz=0.0,
)  # fmt: skip


def test_noise_free_velocity_step_is_the_exact_arc_increment() -> None:
    poses = np.array([[0.0, 0.0, 90.0], [5.0, -3.0, 200.0]])
    vel = np.array([[2.0, 10.0], [0.5, -4.0]])  # m/s, deg/s
    out, v2 = propagate_velocity(poses, vel, 1.5, QUIET, np.random.default_rng(0))
    expect = compose(poses, np.column_stack([vel[:, 0] * 1.5, np.zeros(2), vel[:, 1] * 1.5]))
    np.testing.assert_allclose(out, expect, atol=1e-12)
    np.testing.assert_allclose(v2[:, 0], vel[:, 0])
    # the turn rate relaxes toward 0 with the correlation time
    np.testing.assert_allclose(v2[:, 1], vel[:, 1] * np.exp(-1.5 / QUIET.turn_tau_s))


def test_speed_noise_is_relative_and_never_negative() -> None:
    rng = np.random.default_rng(1)
    noise = VelocityNoise()
    n = 20000
    poses = np.zeros((n, 3))
    for v0 in (1.0, 10.0):
        vel = np.column_stack([np.full(n, v0), np.zeros(n)])
        _, v = propagate_velocity(poses, vel, 4.0, noise, rng)
        assert np.all(v[:, 0] >= 0)
        sd = float(np.std(v[:, 0]))
        # log-speed sd 0.1/sqrt(s) over 4 s (0.2 relative) plus 0.2 m/s per sqrt(s) (0.4)
        expect = np.hypot(v0 * 0.2, 0.4)
        assert abs(sd - expect) < 0.15 * expect, (v0, sd, expect)


def test_initial_speeds_follow_the_hint() -> None:
    v = initial_velocities(10000, VelocityNoise(), np.random.default_rng(2), speed_hint_mps=8.0)
    near = np.abs(v[:, 0] - 8.0) < 2.5
    assert 0.5 < near.mean() < 0.75  # half around the hint, 1/3 of the uniform half too
    assert np.all(v[:, 0] >= 0) and np.all(v[:, 0] <= VelocityNoise().max_speed_mps)
    v0 = initial_velocities(10000, VelocityNoise(), np.random.default_rng(2))
    assert abs(float(np.mean(np.abs(v0[:, 0] - 8.0) < 2.5)) - 5.0 / 15.0) < 0.03


def test_gps_nis_is_chi_square_for_honest_fixes() -> None:
    rng = np.random.default_rng(3)
    p_cov = np.diag([4.0, 1.0, 25.0])
    r_cov = np.diag([9.0, 9.0])
    est = Estimate(np.array([10.0, 20.0, 0.0]), p_cov)
    d = rng.multivariate_normal([0, 0], p_cov[:2, :2] + r_cov, 20000)
    nis = np.array([gps_nis(est, est.pose[:2] + x, r_cov) for x in d[:2000]])
    assert abs(nis.mean() - 2.0) < 0.15  # chi-square with 2 dof
    assert abs(np.mean(nis > 13.8) - 0.001) < 0.003
    assert gps_nis(est, est.pose[:2] + np.array([100.0, 0.0]), r_cov) > 500  # a 100 m jump


def test_unnormalized_score_agrees_between_overlapping_tiles() -> None:
    """One score function on two tiles: per-tile volumes differ by their normalizers, the
    scores (volume + log-evidence, tempered) agree at common poses."""
    truth = np.array([3.0, -2.0, 40.0])
    out = []
    for centre in ((0.0, 0.0), (9.0, 5.0)):
        g = simulate.tile_grid(centre, 16.0)
        xs = g.x0 + np.arange(g.width) * g.resolution
        ys = g.y0 - np.arange(g.height) * g.resolution
        score = np.broadcast_to(
            -0.5
            * ((xs[None, None, :] - truth[0]) ** 2 + (ys[None, :, None] - truth[1]) ** 2)
            / 64.0,
            (16, g.height, g.width),
        )
        lse = float(np.log(np.exp(score).sum()))
        for temperature in (1.0, 3.0):
            lik = VolumeLikelihood(score - lse, g, LikelihoodConfig(temperature), lse)
            out.append((temperature, lik))
    poses = np.array([[3.0, -2.0, 40.0], [1.0, 1.0, 90.0], [5.0, 0.0, 10.0]])
    for t in (1.0, 3.0):
        a, b = (lk for tt, lk in out if tt == t)
        np.testing.assert_allclose(a.log_score(poses), b.log_score(poses), atol=1e-3)
        assert not np.allclose(a.log_likelihood(poses), b.log_likelihood(poses), atol=0.1)


def test_the_turn_of_odometry_without_a_scale_steers_the_particles_through_a_corner() -> None:
    """A camera at 4 m/s (1 s frames) turns by 90 deg over two frames. Particles at
    its speed, moved noise-free with visual odometry's turns (its step lengths are
    meaningless without a scale), follow the camera's path exactly (the increments
    composed by hand); on their own turn rates they go on straight, 19.8 m off at the end."""
    from filters import ParticleFilter, ParticleFilterConfig

    def filter_at_speed() -> ParticleFilter:
        pf = ParticleFilter(ParticleFilterConfig(num_particles=100, velocity=QUIET),
                            np.random.default_rng(0))  # fmt: skip
        pf.initialize(None, [0.0, 0.0], np.eye(2))
        pf.particles = np.zeros((100, 3))
        pf.velocity = np.column_stack([np.full(100, 4.0), np.zeros(100)])
        return pf

    vo, alone = filter_at_speed(), filter_at_speed()
    truth = np.zeros(3)
    for turn in (0.0, -45.0, -45.0, 0.0, 0.0, 0.0):
        truth = compose(truth, np.array([4.0, 0.0, turn]))
        vo.predict(None, 1.0, unscaled=np.array([0.6, 0.02, turn]))
        alone.predict(None, 1.0)
        np.testing.assert_allclose(vo.particles, np.broadcast_to(truth, (100, 3)), atol=1e-9)
    np.testing.assert_allclose(np.hypot(*(alone.particles[:, :2] - truth[:2]).T), 19.83, atol=0.01)


def test_the_heading_prior_is_read_at_each_headings_bin() -> None:
    """Four bins centred on 0, 90, 180 and 270 deg, the prior not normalized: a heading
    takes its nearest bin's share (350 deg: bin 0; 44 deg: bin 0; 46 deg: bin 1); an
    empty bin gives a very low but finite value; a prior of zeros or NaN is refused."""
    from filters.motion import heading_log_prior

    got = heading_log_prior([10.0, 350.0, 44.0, 46.0, 180.0, 275.0], [7.0, 1.0, 2.0, 0.0])
    want = np.log([0.7, 0.7, 0.7, 0.1, 0.2, 1e-12])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    for bad in ([0.0, 0.0], [1.0, np.nan], [1.0, -0.5], []):
        with pytest.raises(ValueError, match="heading prior"):
            heading_log_prior([0.0], bad)


def test_the_particle_filter_weighs_its_start_by_a_heading_prior() -> None:
    """Started on a GPS prior (headings uniform) and weighed by a heading prior of 0.7 on
    bin 0 (-45..45 deg) and 0.1 on each other bin: the particles in bin 0 hold exactly
    0.7 n0 / (0.7 n0 + 0.1 (n - n0)) of the weight, n0 their count."""
    from filters import ParticleFilter, ParticleFilterConfig

    pf = ParticleFilter(ParticleFilterConfig(num_particles=4000), np.random.default_rng(3))
    pf.initialize(None, np.zeros(2), np.eye(2), heading_prior=[0.7, 0.1, 0.1, 0.1])
    yaw = pf.particles[:, 2] % 360.0
    in0 = (yaw < 45.0) | (yaw >= 315.0)
    n, n0 = len(yaw), int(in0.sum())
    assert 800 < n0 < 1200  # uniform headings: about a quarter
    share = float(np.exp(pf.log_weights[in0]).sum())
    assert share == pytest.approx(0.7 * n0 / (0.7 * n0 + 0.1 * (n - n0)), rel=1e-9)


def test_the_grid_tracker_weighs_its_start_by_a_heading_prior() -> None:
    """The grid tracker's yaw marginal after a GPS start (uniform yaw) weighed by a prior
    over 4 bins is that prior read at each of its own yaw bins, normalized."""
    from filters.motion import heading_log_prior
    from filters.trackers import GridTracker

    tr = GridTracker()
    prior = [0.4, 0.3, 0.2, 0.1]
    tr.initialize(None, np.zeros(2), np.eye(2) * 4.0, heading_prior=prior)
    assert tr.gf is not None
    b = np.exp(tr.gf.log_belief)
    k = b.shape[0]
    want = np.exp(heading_log_prior(np.arange(k) * 360.0 / k, prior))
    np.testing.assert_allclose(b.sum(axis=(1, 2)), want / want.sum(), rtol=1e-6)


def test_a_share_of_one_minus_exp_minus_rate_dt_turns_around_in_place() -> None:
    """With only the turn-around noise on: over dt = 4 s at 0.05 turns per second,
    1 - exp(-0.2) = 18.1 % of the hypotheses turn around (binomial, 20000 of them: within
    4 sd); those head exactly 180 deg back with their forward step uniform over
    [-v dt, v dt] (mean 0, sd v dt / sqrt(3)) and no sideways step; the others move
    v dt straight on; speeds are kept."""
    n, v, dt, rate = 20000, 1.5, 4.0, 0.05
    noise = dataclasses.replace(QUIET, turn_around_rate_hz=rate)
    poses = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, 30.0)])
    vel = np.column_stack([np.full(n, v), np.zeros(n)])
    out, v2 = propagate_velocity(poses, vel, dt, noise, np.random.default_rng(4))
    back = np.abs(yaw_difference(out[:, 2], 210.0)) < 1e-9
    on = np.abs(yaw_difference(out[:, 2], 30.0)) < 1e-9
    assert np.all(back | on)
    p = 1.0 - np.exp(-rate * dt)
    assert abs(back.mean() - p) < 4.0 * np.sqrt(p * (1 - p) / n)
    inc = between(poses, out)  # in the start pose's frame
    np.testing.assert_allclose(inc[on, :2], np.broadcast_to([v * dt, 0.0], (int(on.sum()), 2)),
                               atol=1e-9)  # fmt: skip
    f = inc[back, 0]
    assert np.all(np.abs(f) <= v * dt + 1e-9) and np.allclose(inc[back, 1], 0.0, atol=1e-9)
    assert abs(f.mean()) < 0.1 and abs(f.std() - v * dt / np.sqrt(3.0)) < 0.1
    np.testing.assert_allclose(v2[:, 0], v)
    # a measured turn (visual odometry without a scale): nobody turns around
    out, _ = propagate_velocity(poses, vel, dt, noise, np.random.default_rng(4), False)
    np.testing.assert_allclose(out[:, 2], 30.0)


def _walk_with_a_u_turn(seed: int, rate_hz: float) -> np.ndarray:
    """A walker at 1 m/s photographed every 4 s (Mapillary) walks 10 frames east, turns
    around and walks back; per-frame volumes are sharp blobs at the truth (1 m, 5 deg) on
    a uniform background, the first frame has a GPS fix. The particle filter without odometry;
    returns the position errors per frame."""
    from filters import ParticleFilter, ParticleFilterConfig, suggest_tile

    truth = [np.array([0.0, 0.0, 90.0])]
    for k in range(1, 20):
        turn = 180.0 if k == 10 else 0.0
        step = 1.0 if k == 10 else 4.0  # 2.5 m on, 1.5 m back
        truth.append(compose(truth[-1], np.array([step, 0.0, turn])))
    t = np.stack(truth)
    rng = np.random.default_rng(seed)
    noise = VelocityNoise(turn_around_rate_hz=rate_hz)
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000, velocity=noise),
                        np.random.default_rng(seed + 100))  # fmt: skip
    err = []
    for k in range(len(t)):
        if k == 0:
            grid = simulate.tile_grid(t[0, :2], 32.0)
        else:
            centre, half = suggest_tile(pf.predict(None, 4.0))
            grid = simulate.tile_grid(centre, half)
        vol = simulate.frame_volume(grid, 64, t[k], rng, num_distractors=0)
        lik = VolumeLikelihood(vol, grid)
        if k == 0:
            pf.initialize(lik, t[0, :2], np.eye(2) * 9.0, speed_hint_mps=1.0)
            est = pf.update(lik, t[0, :2], np.eye(2) * 9.0)
        else:
            est = pf.update(lik)
        err.append(float(np.hypot(*(est.pose[:2] - t[k, :2]))))
    return np.array(err)


def test_the_filter_follows_a_walker_who_turns_around() -> None:
    """With the turn-around component the filter stays within 1.5 m on every frame,
    through the U-turn, in each of four seeds; without it the turn is beyond what one
    step's turn rate reaches (bar its tail) and the turn gate keeps the volume's samples
    from turning the track: on the frame after the turn it is 2.6 m off on average over
    the same seeds (0.9-4.7 m; asserted above 1.5 m)."""
    at_turn = []
    for seed in range(4):
        with_turns = _walk_with_a_u_turn(seed, 0.005)
        assert np.all(with_turns < 1.5), (seed, with_turns)
        at_turn.append(_walk_with_a_u_turn(seed, 0.0)[10])
    assert np.mean(at_turn) > 1.5, at_turn
