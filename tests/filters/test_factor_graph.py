from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from filters import (
    ParticleFilter,
    ParticleFilterConfig,
    VolumeLikelihood,
    VolumeMode,
    simulate,
    smooth_batch,
    smoother_config,
    suggest_tile,
)
from filters.factor_graph import (
    build_graph,
    local_cov_to_world,
    mixture_cost,
    pose_to_gtsam,
    world_cov_to_local,
)
from rho_track.errors import ConfigError
from rho_track.geo import between

MEAS_COV = np.diag([0.3**2, 0.3**2, 2.0**2])


def _mode(pose, cov=MEAS_COV, log_weight=0.0) -> VolumeMode:
    return VolumeMode(np.asarray(pose, np.float64), np.asarray(cov, np.float64), log_weight, 0.0)


def _straight(n: int, rng: np.random.Generator):
    truth = np.column_stack([np.arange(n) * 1.0, np.zeros(n), np.full(n, 90.0)])  # east
    deltas = simulate.drifting_odometry(
        truth, rng, scale_bias=0.0, yaw_bias_deg=0.0, sd_m=0.02, sd_deg=0.2
    )
    return truth, deltas


def test_odometry_only_plus_one_prior_is_dead_reckoning() -> None:
    rng = np.random.default_rng(0)
    truth = simulate.trajectory(60, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    dr = simulate.dead_reckoning(truth[0], deltas)
    initial = dr + rng.normal(0, [1.0, 1.0, 5.0], dr.shape)  # LM has work to do
    modes: list[list[VolumeMode]] = [[] for _ in truth]
    modes[0] = [_mode(truth[0], np.diag([1e-4, 1e-4, 1e-4]))]
    res = smooth_batch(initial, list(deltas), modes)
    assert np.max(simulate.position_errors(res.poses, dr)) < 1e-5
    assert np.max(simulate.yaw_errors(res.poses, dr)) < 1e-5


def test_robust_factor_ignores_one_outlier_on_a_straight_line() -> None:
    rng = np.random.default_rng(1)
    truth, deltas = _straight(30, rng)
    meas = truth + np.column_stack([rng.normal(0, 0.3, (30, 2)), rng.normal(0, 2.0, 30)])
    meas[15, 1] += 15.0  # one measurement 15 m off to the side
    modes = [[_mode(m)] for m in meas]
    initial = simulate.dead_reckoning(truth[0], deltas)
    for kernel, optimizer in (("huber", "lm"), ("cauchy", "lm"), ("none", "gnc")):
        conf = smoother_config(measurement="mode", robust=kernel, optimizer=optimizer)
        res = smooth_batch(initial, list(deltas), modes, config=conf)
        err = simulate.position_errors(res.poses, truth)
        assert err[15] < 0.3, (kernel, err[15])
        assert np.max(err) < 0.4
    plain = smooth_batch(
        initial, list(deltas), modes, config=smoother_config(robust="none", optimizer="lm")
    )
    assert simulate.position_errors(plain.poses, truth)[15] > 0.45  # without it, it is pulled


def test_gnc_smoother_ignores_a_40_frame_gps_jump() -> None:
    """Frames 30-69 of 100 have GPS fixes 100 m east; weak, noisy volume modes everywhere.
    GNC (TLS, motion links as known inliers) lets go of the jumped fixes; Huber's pull on
    an outlier never fades, so LM + Huber drags the jumped stretch (and frames around it)."""
    rng = np.random.default_rng(3)
    n = 100
    truth = simulate.trajectory(n, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    meas = truth + np.column_stack([rng.normal(0, 1.0, (n, 2)), rng.normal(0, 3.0, n)])
    modes = [[_mode(m, np.diag([4.0, 4.0, 25.0]))] for m in meas]
    gps = truth[:, :2] + rng.normal(0, 3.0, (n, 2))
    gps[30:70, 0] += 100.0
    fixes = [(g, np.eye(2) * 9.0) for g in gps]
    initial = simulate.dead_reckoning(truth[0], deltas)
    gnc = smooth_batch(
        initial, list(deltas), modes, fixes, smoother_config(optimizer="gnc", gps_inflation=2.0)
    )
    huber = smooth_batch(
        initial, list(deltas), modes, fixes, smoother_config(optimizer="lm", gps_inflation=2.0)
    )
    e_gnc = simulate.position_errors(gnc.poses, truth)
    e_huber = simulate.position_errors(huber.poses, truth)
    assert np.max(e_gnc) < 3.0, np.max(e_gnc)
    assert np.median(e_gnc[30:70]) < 1.5
    assert np.median(e_huber[30:70]) > 2 * np.median(e_gnc[30:70])


def _multimodal(n: int, rng: np.random.Generator, wrong_fraction: float = 0.3):
    truth = simulate.trajectory(n, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    modes = []
    for t in truth:
        good = _mode(t + np.r_[rng.normal(0, 0.3, 2), rng.normal(0, 2.0)], log_weight=np.log(0.6))
        ang = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(8, 30)
        bad_pose = t + np.r_[r * np.cos(ang), r * np.sin(ang), rng.uniform(-90, 90)]
        wrong = rng.random() < wrong_fraction
        bad = _mode(bad_pose, log_weight=np.log(0.8 if wrong else 0.3))
        modes.append([bad, good] if wrong else [good, bad])
    return truth, deltas, modes


def test_max_mixture_beats_the_single_mode_on_multimodal_volumes() -> None:
    rng = np.random.default_rng(2)
    truth, deltas, modes = _multimodal(200, rng)
    initial = simulate.dead_reckoning(truth[0], deltas) + rng.normal(
        0, [0.5, 0.5, 2.0], truth.shape
    )
    initial[0] = truth[0]
    ate = {}
    for meas in ("mode", "max_mixture"):
        res = smooth_batch(initial, list(deltas), modes, config=smoother_config(measurement=meas))
        ate[meas] = float(np.sqrt(np.mean(simulate.position_errors(res.poses, truth) ** 2)))
        if meas == "max_mixture":
            good = [1 if ms[0].log_weight > np.log(0.7) else 0 for ms in modes]
            assert np.mean(np.array(res.selection) == np.array(good)) > 0.97
    assert ate["max_mixture"] < 0.35
    assert ate["max_mixture"] < ate["mode"]


def test_max_mixture_starts_from_the_initial_guess_the_top_modes_or_the_better_of_both() -> None:
    """Per frame two modes: the right one, and a heavier wrong one 12 m to the side that is
    just as consistent with the odometry (a parallel street). Started from the filter's
    right track ("initial") the first selection takes the modes likely there and stays;
    started from every frame's top mode ("top") the first solve lands on the wrong street,
    where the re-selection keeps the wrong modes: a local optimum of the mixture. "both"
    solves from each and keeps the lower mixture cost: the wrong street when its modes are
    the more probable (heavier, as sharp), the right one when its sharper modes outweigh
    the other's weight (4x the variance)."""
    rng = np.random.default_rng(5)
    truth, deltas = _straight(30, rng)
    side = np.array([0.0, 12.0, 0.0])
    initial = truth + np.column_stack([rng.normal(0, 0.5, (30, 2)), rng.normal(0, 2.0, 30)])
    for wrong_var, both_right in ((1.0, False), (4.0, True)):
        modes = [[_mode(t + side, MEAS_COV * wrong_var, np.log(0.55)),
                  _mode(t, log_weight=np.log(0.45))] for t in truth]  # fmt: skip
        err, cost = {}, {}
        for start in ("initial", "top", "both"):
            conf = smoother_config(mixture_start=start)
            res = smooth_batch(initial, list(deltas), modes, config=conf)
            err[start] = simulate.position_errors(res.poses, truth)
            graph, values, _ = build_graph(res.poses, list(deltas), modes, None, conf,
                                           res.selection)  # fmt: skip
            cost[start] = mixture_cost(graph, values, modes, res.selection, conf)
            if start != "both":
                assert res.selection == [1 if start == "initial" else 0] * 30, start
        assert np.max(err["initial"]) < 0.3
        assert np.min(err["top"]) > 11.0
        assert (cost["initial"] < cost["top"]) == both_right
        assert np.allclose(err["both"], err["initial" if both_right else "top"])
        assert cost["both"] == pytest.approx(min(cost["initial"], cost["top"]))
    with pytest.raises(ConfigError, match="mixture_start"):
        smoother_config(mixture_start="first")


def test_batch_covariances_are_better_than_one_measurement() -> None:
    rng = np.random.default_rng(3)
    truth, deltas, modes = _multimodal(80, rng, wrong_fraction=0.0)
    initial = simulate.dead_reckoning(truth[0], deltas)
    conf = smoother_config(measurement="mode", optimizer="lm")
    batch = smooth_batch(initial, list(deltas), modes, config=conf, covariances=True)
    assert batch.covariances is not None and batch.covariances.shape == (len(truth), 3, 3)
    sd = np.sqrt(batch.covariances[:, :2, :2].diagonal(axis1=1, axis2=2))
    assert np.all(sd < 0.3) and np.all(sd > 0.02)  # better than one measurement, not zero


def test_the_covariance_scale_scales_the_marginals_and_moves_no_pose() -> None:
    rng = np.random.default_rng(12)
    truth, deltas, modes = _multimodal(40, rng, wrong_fraction=0.2)
    initial = simulate.dead_reckoning(truth[0], deltas)
    out = {
        s: smooth_batch(initial, list(deltas), modes, config=smoother_config(covariance_scale=s),
                        covariances=True)
        for s in (1.0, 0.4)
    }  # fmt: skip
    np.testing.assert_array_equal(out[0.4].poses, out[1.0].poses)
    assert out[1.0].covariances is not None and out[0.4].covariances is not None
    np.testing.assert_allclose(out[0.4].covariances, 0.4 * out[1.0].covariances, rtol=1e-12)
    with pytest.raises(ConfigError, match="covariance_scale"):
        smoother_config(covariance_scale=0.0)


def test_covariance_rotation_into_the_gtsam_frame() -> None:
    cov = np.array([[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 9.0]])
    rad2 = np.radians(1.0) ** 2
    # heading east (yaw 90 = theta 0): body x = east
    np.testing.assert_allclose(
        world_cov_to_local([0, 0, 90.0], cov), np.diag([4.0, 1.0, 9 * rad2]), atol=1e-12
    )
    # heading north (yaw 0 = theta pi/2): body x = north
    np.testing.assert_allclose(
        world_cov_to_local([0, 0, 0.0], cov), np.diag([1.0, 4.0, 9 * rad2]), atol=1e-12
    )
    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 3))
    full = a @ a.T + np.eye(3)
    pose = [3.0, -2.0, 123.0]
    np.testing.assert_allclose(
        local_cov_to_world(pose, world_cov_to_local(pose, full)), full, atol=1e-10
    )
    # GTSAM's own marginal of a lone prior, mapped back, is the world covariance
    g = gtsam.NonlinearFactorGraph()
    g.add(
        gtsam.PriorFactorPose2(
            X(0),
            pose_to_gtsam(pose),
            gtsam.noiseModel.Gaussian.Covariance(world_cov_to_local(pose, full)),
        )
    )
    v = gtsam.Values()
    v.insert(X(0), pose_to_gtsam(pose))
    marg = gtsam.Marginals(g, v).marginalCovariance(X(0))
    np.testing.assert_allclose(local_cov_to_world(pose, marg), full, rtol=1e-8)
    # and the mode's cross-covariance sign survives: a world perturbation along the
    # covariance's principal axis is cheap in the factor
    ev, vec = np.linalg.eigh(full)
    f = g.at(0)
    for j, scale in ((0, 1.0), (2, 1.0)):
        d = vec[:, j] * np.sqrt(ev[j]) * scale
        p2 = np.asarray(pose) + d
        v2 = gtsam.Values()
        v2.insert(X(0), pose_to_gtsam(p2))
        assert f.error(v2) == pytest.approx(0.5, rel=0.02)


def test_filter_then_smoother_on_volumes() -> None:
    """The pipeline on synthetic volumes: filter, top-K modes per frame, batch smoothing
    initialized from the filter; with the Huber kernel smoothing is better on average,
    with the default Cauchy within 0.1 m of the filter; neither is ever 1 m off."""
    rng = np.random.default_rng(5)
    n = 40
    truth = simulate.trajectory(n, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    gps = truth[:, :2] + rng.normal(0, 5.0, (n, 2))
    gcov = np.diag([25.0, 25.0])
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(6))
    filtered, modes = [], []
    for i in range(n):
        if i == 0:
            grid = simulate.tile_grid(gps[0], 32.0)
        else:
            grid = simulate.tile_grid(*suggest_tile(pf.predict(deltas[i - 1])))
        lik = VolumeLikelihood(simulate.frame_volume(grid, 64, truth[i], rng, meas_sd_m=0.6), grid)
        if i == 0:
            pf.initialize(lik, gps[0], gcov)
        filtered.append(pf.update(lik, gps[i], gcov).pose)
        modes.append(lik.modes(3))
    filtered_arr = np.stack(filtered)
    e_f = simulate.position_errors(filtered_arr, truth)[5:]
    fixes = [(g, gcov) for g in gps]
    huber = smooth_batch(filtered_arr, list(deltas), modes, fixes, smoother_config(robust="huber",
                         robust_k=1.345))  # fmt: skip
    e_h = simulate.position_errors(huber.poses, truth)[5:]
    assert np.mean(e_h) < np.mean(e_f)
    assert np.max(e_h) < 1.0
    # the default Cauchy (k = 1) down-weights a mode 1 sd off by half: on these volumes,
    # whose top mode is always right, it averages less (bench/README.md, "The smoother
    # lets go of wrong modes")
    res = smooth_batch(filtered_arr, list(deltas), modes, fixes)
    e_s = simulate.position_errors(res.poses, truth)[5:]
    assert np.max(e_s) < 1.0
    assert np.mean(e_s) < np.mean(e_f) + 0.1


def test_without_odometry_the_heading_comes_from_the_modes_not_the_filters_turns() -> None:
    """No odometry: the links are the filter's velocity increments, here with a turn rate
    off by 20 deg per frame (a filter hopping between a weak volume's modes), and each
    frame's mode is right (1 m, 5 deg): the smoothed heading and position are the modes'
    (the rendered case: tests/pipeline/test_pinhole_sequence.py)."""
    rng = np.random.default_rng(21)
    n = 80
    truth = simulate.trajectory(n, rng)
    motions = []
    for i in range(n - 1):
        d = between(truth[i], truth[i + 1])
        motions.append(np.array([np.hypot(d[0], d[1]), 0.0, d[2] + rng.normal(0, 20.0)]))
    cov = np.diag([1.0, 1.0, 25.0])
    modes = [[_mode(t + np.r_[rng.normal(0, 1.0, 2), rng.normal(0, 5.0)], cov)] for t in truth]
    initial = truth + rng.normal(0, [3.0, 3.0, 20.0], truth.shape)
    res = smooth_batch(initial, [None] * (n - 1), modes, motions=motions)
    assert np.median(np.abs(simulate.yaw_errors(res.poses, truth))) < 4.0
    assert np.median(simulate.position_errors(res.poses, truth)) < 1.0


def test_smoother_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError):
        smoother_config(robust="tukey")
    with pytest.raises(ConfigError):
        smoother_config(kernel="huber")


def _gauss_markov(t: np.ndarray, sb: float, sw: float, tau: float, rng: np.random.Generator):
    """GPS errors ``[N x 2]`` of a first-order Gauss-Markov bias (std ``sb``, correlation
    time ``tau``) plus white noise ``sw``, and their covariance over the frames (per axis)."""
    lag = np.abs(t[:, None] - t[None, :])
    cov = sb**2 * np.exp(-lag / tau) + sw**2 * np.eye(len(t))
    return np.linalg.cholesky(cov) @ rng.normal(0.0, 1.0, (len(t), 2)), cov


def test_the_gps_bias_model_is_the_gaussian_posterior_of_its_model() -> None:
    """``gps_model="bias"`` through ``smooth_records``: with headings held (a tight turn
    on every link and at frame 0) the graph is linear in the positions, so the smoother
    must give the closed-form Gaussian posterior of each axis: odometry differences D x =
    u (std q), fixes z = x + e with e's Gauss-Markov-plus-white covariance S over the
    frames, the weak anchor: x = (D'D/q^2 + S^-1 + A)^-1 (D'u/q^2 + S^-1 z + A x0), its
    covariance the inverse (the odometry's scale held: a scale state makes it nonlinear).
    The independent-fix model ("inflated") is another estimate."""
    from filters.motion import OdometryNoise, SensorNoise
    from rho_track.pipeline.smoothing import FrameRecord, smooth_records

    rng = np.random.default_rng(7)
    n, sb, sw, tau, q, anchor = 40, 6.0, 2.0, 30.0, 0.05, 100.0
    t = np.cumsum(rng.uniform(0.8, 1.6, n))  # irregular frame times, s
    truth = simulate.trajectory(n, rng)
    deltas = between(truth[:-1], truth[1:])
    err, cov = _gauss_markov(t, sb, sw, tau, rng)
    z = truth[:, :2] + err
    var = sb**2 + sw**2
    heading = _mode(truth[0], np.diag([1e6, 1e6, 1e-4]))  # holds the rotation only
    init = truth + np.array([3.0, -2.0, 0.0])
    recs = [
        FrameRecord(int(t[i] * 1e9), deltas[i - 1] if i else None, None,
                    [heading] if i == 0 else [], (z[i], np.eye(2) * var), init[i])
        for i in range(n)
    ]  # fmt: skip
    links = SensorNoise(odometry=OdometryNoise(0.0, q, 1e-3, 0.0, 0.0))
    conf = smoother_config(gps_model="bias", gps_bias_tau_s=tau, gps_white_share=sw**2 / var,
                           gps_robust_k=1e6, anchor_sigma=anchor, min_sigma_deg=1e-3,
                           odometry_scale="filter")  # fmt: skip
    out = smooth_records(recs, conf, links)
    assert out is not None
    poses, covs = out.poses, out.covariances
    d = np.diff(np.eye(n), axis=0)  # [n-1 x n]
    a = np.zeros((n, n))
    a[0, 0] = 1.0 / anchor**2
    info = d.T @ d / q**2 + np.linalg.inv(cov) + a
    post = np.linalg.inv(info)
    for axis in (0, 1):
        u = np.diff(truth[:, axis])
        want = post @ (d.T @ u / q**2 + np.linalg.solve(cov, z[:, axis]) + a[:, 0] * init[0, axis])
        np.testing.assert_allclose(poses[:, axis], want, atol=1e-3)
        np.testing.assert_allclose(covs[:, axis, axis], np.diag(post), rtol=1e-2)
    assert np.abs(poses[:, :2] - truth[:, :2]).max() > 0.5  # the fixes' bias moved it
    infl = smooth_records(
        recs, smoother_config(gps_robust_k=1e6, anchor_sigma=anchor, min_sigma_deg=1e-3), links
    )
    assert infl is not None
    assert np.abs(infl.poses[:, :2] - poses[:, :2]).max() > 0.05


def test_the_gps_bias_factors_jacobians_match_finite_differences() -> None:
    """The fix factor ``t(X) + B - z`` and the Gauss-Markov step ``B1 - phi B0``: their
    linearized Jacobians against central differences of the whitened errors."""
    from gtsam.symbol_shorthand import B

    from filters.factor_graph import gps_bias_factors

    fixes = [(np.array([3.0, -1.0]), np.eye(2) * 30.0), None,
             (np.array([5.0, 1.0]), np.eye(2) * 40.0)]  # fmt: skip
    conf = smoother_config(gps_model="bias")
    chain, factors, valid = gps_bias_factors(fixes, [0.0, 1.0, 2.5], conf, robust=False)
    assert (len(chain), len(factors), len(valid)) == (2, 2, 2)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose2(1.0, 2.0, 0.7))
    v.insert(X(2), gtsam.Pose2(4.0, -1.0, -2.1))
    v.insert(B(0), np.array([0.5, -0.3]))
    v.insert(B(1), np.array([-1.2, 0.8]))
    h = 1e-6
    for f in [*chain, *factors]:
        a, _ = f.linearize(v).jacobian()
        cols, numeric = 0, []
        for key in f.keys():
            dim = 3 if gtsam.Symbol(key).chr() == ord("x") else 2
            for k in range(dim):
                d = np.zeros(dim)
                d[k] = h
                vp, vm = gtsam.Values(v), gtsam.Values(v)
                if dim == 3:
                    p = v.atPose2(key)
                    vp.update(key, p.retract(d))
                    vm.update(key, p.retract(-d))
                else:
                    vp.update(key, v.atPoint2(key) + d)
                    vm.update(key, v.atPoint2(key) - d)
                numeric.append((f.whitenedError(vp) - f.whitenedError(vm)) / (2 * h))
            cols += dim
        np.testing.assert_allclose(a, np.column_stack(numeric), atol=1e-6)


def test_the_scaled_odometry_factors_jacobians_match_finite_differences() -> None:
    """``Logmap(z(s)^-1 X0^-1 X1)`` with the increment's translation times the scale state
    S(0): its linearized Jacobians (both poses and the scale) against central
    differences of the whitened error, on a turning increment."""
    from gtsam.symbol_shorthand import S

    from filters.factor_graph import scaled_odometry_factor
    from filters.motion import OdometryNoise

    f = scaled_odometry_factor(0, np.array([4.0, 0.7, 12.0]), OdometryNoise(), 1.03)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose2(1.0, 2.0, 0.4))
    v.insert(X(1), gtsam.Pose2(4.0, 5.0, 0.1))
    v.insert(S(0), np.array([1.03]))
    a, _ = f.linearize(v).jacobian()
    h, numeric = 1e-6, []
    for key, dim in ((X(0), 3), (X(1), 3), (S(0), 1)):
        for k in range(dim):
            d = np.zeros(dim)
            d[k] = h
            vp, vm = gtsam.Values(v), gtsam.Values(v)
            if dim == 3:
                vp.update(key, v.atPose2(key).retract(d))
                vm.update(key, v.atPose2(key).retract(-d))
            else:
                vp.update(key, v.atVector(key) + d)
                vm.update(key, v.atVector(key) - d)
            numeric.append((f.whitenedError(vp) - f.whitenedError(vm)) / (2 * h))
    np.testing.assert_allclose(a, np.column_stack(numeric), atol=1e-6)
    # at the scale and poses of the increment itself the error is zero
    w = gtsam.Values()
    w.insert(X(0), gtsam.Pose2(0.0, 0.0, 0.0))
    w.insert(X(1), gtsam.Pose2(4.0 * 1.03, 0.7 * 1.03, -np.deg2rad(12.0)))
    w.insert(S(0), np.array([1.03]))
    assert f.error(w) == pytest.approx(0.0, abs=1e-18)


def test_the_smoother_estimates_the_odometrys_scale_from_the_modes() -> None:
    """Odometry 6 % long on a 60-frame loop, modes with 1.5 m noise: the scale state finds
    the factor the truth implies (1 / 1.06) within 0.01 from the wrong 1.0 (the prior's
    mean), and the track is closer to the truth than with the scale held at 1.0; held
    (``odometry_scale="filter"``, or GNC), the result reports the factor it was given."""
    rng = np.random.default_rng(11)
    truth = simulate.trajectory(60, rng)
    deltas = simulate.drifting_odometry(truth, rng, scale_bias=0.06, yaw_bias_deg=0.0,
                                        sd_m=0.02, sd_deg=0.2)  # fmt: skip
    meas = truth + np.column_stack([rng.normal(0, 1.5, (60, 2)), rng.normal(0, 3.0, 60)])
    cov = np.diag([1.5**2, 1.5**2, 3.0**2])
    modes = [[_mode(m, cov)] for m in meas]
    initial = simulate.dead_reckoning(meas[0], deltas)
    est = smooth_batch(initial, list(deltas), modes)
    held = smooth_batch(initial, list(deltas), modes,
                        config=smoother_config(odometry_scale="filter"))  # fmt: skip
    assert est.odometry_scale == pytest.approx(1 / 1.06, abs=0.01)
    assert held.odometry_scale == 1.0
    e_est = simulate.position_errors(est.poses, truth)
    e_held = simulate.position_errors(held.poses, truth)
    assert np.sqrt(np.mean(e_est**2)) < 0.6 * np.sqrt(np.mean(e_held**2))
    # given the right factor, holding it is as good as estimating it
    right = smooth_batch(initial, list(deltas), modes, odometry_scale=1 / 1.06,
                         config=smoother_config(odometry_scale="filter"))  # fmt: skip
    assert np.sqrt(np.mean(simulate.position_errors(right.poses, truth) ** 2)) == pytest.approx(
        np.sqrt(np.mean(e_est**2)), abs=0.1
    )
    gnc = smooth_batch(initial, list(deltas), modes, odometry_scale=0.97,
                       config=smoother_config(optimizer="gnc", robust="none"))  # fmt: skip
    assert gnc.odometry_scale == 0.97
    # no odometry link: no scale state, the factor as given
    none = smooth_batch(initial, [None] * 59, modes, odometry_scale=0.97)
    assert none.odometry_scale == 0.97
