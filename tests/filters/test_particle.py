from __future__ import annotations

import numpy as np
import pytest

from filters import (
    Estimate,
    LikelihoodConfig,
    ParticleFilter,
    ParticleFilterConfig,
    VolumeLikelihood,
    simulate,
    suggest_tile,
)
from filters.estimates import dominant_mode, gps_nis, posterior_mean
from filters.motion import VelocityNoise
from rho_track.errors import ConfigError
from rho_track.geo import yaw_difference

K = 64
GPS_SD = 5.0
GPS_COV = np.diag([GPS_SD**2, GPS_SD**2])
# without odometry no particle turns back (tests that compare a mode with all particles)
NO_TURN_AROUND = ParticleFilterConfig(
    num_particles=4000, velocity=VelocityNoise(turn_around_rate_hz=0)
)


def run_filter(
    truth: np.ndarray,
    deltas: np.ndarray,
    seed: int,
    gps: np.ndarray | None = None,
    centre_on_prediction: bool = True,
    use_gps_likelihood: bool = True,
    **overrides: object,
) -> np.ndarray:
    """Run the filter loop of ``localize``: predict, tile around the prediction (or the
    GPS fix), volume there, update. Returns the estimates ``[N x 3]``."""
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(
        ParticleFilterConfig(**{"num_particles": 2000, **overrides}),
        np.random.default_rng(seed + 1),
    )
    out = []
    for i in range(len(truth)):
        fix = gps[i] if gps is not None else None
        if i == 0 or not centre_on_prediction:
            if i > 0:
                pf.predict(deltas[i - 1])
            assert fix is not None
            grid = simulate.tile_grid(fix, 32.0)
        else:
            centre, half = suggest_tile(pf.predict(deltas[i - 1]))
            grid = simulate.tile_grid(centre, half)
        lik = VolumeLikelihood(simulate.frame_volume(grid, K, truth[i], rng), grid)
        if i == 0:
            pf.initialize(lik, fix, GPS_COV if fix is not None else None)
        g = (fix, GPS_COV) if (use_gps_likelihood and fix is not None) else (None, None)
        out.append(pf.update(lik, *g).pose)
    return np.stack(out)


def _sequence(seed: int, n: int = 40):
    rng = np.random.default_rng(seed)
    truth = simulate.trajectory(n, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (n, 2))
    return truth, deltas, gps


@pytest.mark.parametrize("seed", [0, 1])
def test_converges_and_beats_dead_reckoning(seed: int) -> None:
    truth, deltas, gps = _sequence(seed)
    est = run_filter(truth, deltas, seed, gps)
    err = simulate.position_errors(est, truth)
    assert np.all(err[5:] < 1.5), err
    assert np.median(err[5:]) < 0.6
    assert np.all(simulate.yaw_errors(est, truth)[5:] < 4.0)
    dr = simulate.dead_reckoning(truth[0], deltas)
    assert simulate.position_errors(dr, truth)[-1] > 3.0  # the odometry does drift


def test_converges_without_gps_from_the_volume_alone() -> None:
    truth, deltas, gps = _sequence(3)
    rng = np.random.default_rng(3)
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(4))
    errs = []
    for i in range(len(truth)):
        if i == 0:
            grid = simulate.tile_grid(gps[0], 48.0)  # no GPS: a larger first tile around a guess
        else:
            centre, half = suggest_tile(pf.predict(deltas[i - 1]))
            grid = simulate.tile_grid(centre, half)
        lik = VolumeLikelihood(simulate.frame_volume(grid, K, truth[i], rng), grid)
        if i == 0:
            pf.initialize(lik)
        errs.append(simulate.position_errors(pf.update(lik).pose, truth[i]))
    assert np.all(np.array(errs[8:]) < 1.5), errs


def test_recovers_after_a_kidnapping() -> None:
    """The camera is teleported 25 m at frame 20; odometry knows nothing. Tiles are
    centred on GPS there (the per-frame protocol), so the new place is on the tile."""
    truth, deltas, _ = _sequence(5, n=45)
    truth = simulate.kidnap(truth, 20, (25.0, -10.0), 60.0)
    rng = np.random.default_rng(6)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (len(truth), 2))
    est = run_filter(truth, deltas, 5, gps, centre_on_prediction=False, use_gps_likelihood=False)
    err = simulate.position_errors(est, truth)
    assert np.all(err[5:20] < 1.5)
    assert np.all(err[22:] < 1.5), err  # found again within 2 frames


@pytest.mark.parametrize(("share", "lag"), [(0.05, 1), (0.3, 0)])
def test_constant_velocity_recovers_after_a_kidnapping(share: float, lag: int) -> None:
    """Without odometry (constant velocity) the injected samples carry
    ``kidnap_prior_velocity`` of the prior: the default holds the prediction for one frame
    against the new place, then the persisting evidence wins; a larger share jumps at
    once."""
    truth, _, _ = _sequence(5, n=45)
    truth = simulate.kidnap(truth, 20, (25.0, -10.0), 60.0)
    gps = truth[:, :2] + np.random.default_rng(6).normal(0, GPS_SD, (len(truth), 2))
    est = run_filter(
        truth, [None] * len(truth), 5, gps, centre_on_prediction=False,
        use_gps_likelihood=False, kidnap_prior_velocity=share,
    )  # fmt: skip
    err = simulate.position_errors(est, truth)
    assert np.all(err[5:20] < 1.5)
    assert np.all(err[20 + lag :] < 1.5), err[20:]
    assert lag == 0 or err[20] > 10.0


def test_no_injection_stays_lost_after_a_kidnapping() -> None:
    """The recovery comes from the injected volume samples (the test above is not vacuous)."""
    truth, deltas, _ = _sequence(5, n=45)
    truth = simulate.kidnap(truth, 20, (25.0, -10.0), 60.0)
    rng = np.random.default_rng(6)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (len(truth), 2))
    est = run_filter(
        truth,
        deltas,
        5,
        gps,
        centre_on_prediction=False,
        use_gps_likelihood=False,
        inject_fraction=0.0,
        inject_max=0.0,
    )
    assert np.median(simulate.position_errors(est, truth)[22:]) > 5.0


def test_augmented_mcl_alone_recovers_from_a_kidnapping() -> None:
    """No fixed injection at all: the drop of the short-term volume fit below the long-term
    one (augmented MCL) re-seeds the filter from the volumes within a few frames."""
    truth, deltas, _ = _sequence(5, n=45)
    truth = simulate.kidnap(truth, 20, (25.0, -10.0), 60.0)
    rng = np.random.default_rng(6)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (len(truth), 2))
    est = run_filter(
        truth, deltas, 5, gps, centre_on_prediction=False, use_gps_likelihood=False,
        inject_fraction=0.0,
    )  # fmt: skip
    err = simulate.position_errors(est, truth)
    assert np.all(err[25:] < 2.0), err[20:]


def test_ignores_a_100m_gps_jump() -> None:
    """GPS jumps 100 m at frame 15 and stays off; tiles follow the filter's prediction
    and the GPS stays a weak robust likelihood, so the track does not follow it."""
    truth, deltas, gps = _sequence(7, n=40)
    gps[15:] += np.array([100.0, 0.0])
    est = run_filter(truth, deltas, 7, gps)
    err = simulate.position_errors(est, truth)
    assert np.all(err[5:] < 1.5), err


def test_dominant_mode_and_circular_yaw() -> None:
    rng = np.random.default_rng(8)
    a = np.column_stack(
        [rng.normal(10, 0.5, 600), rng.normal(0, 0.5, 600), rng.normal(0, 3, 600) % 360]
    )
    b = np.column_stack(
        [rng.normal(-20, 0.5, 400), rng.normal(5, 0.5, 400), rng.uniform(0, 360, 400)]
    )
    est = dominant_mode(np.vstack([a, b]), np.zeros(1000), radius_m=5.0)
    assert isinstance(est, Estimate)
    assert np.hypot(est.pose[0] - 10, est.pose[1]) < 0.1
    assert min(est.pose[2], 360 - est.pose[2]) < 0.5  # around 0/360, not 180
    assert est.mass == pytest.approx(0.6, abs=0.01)
    assert np.sqrt(est.covariance[2, 2]) == pytest.approx(3.0, rel=0.15)


@pytest.mark.parametrize("sd", [0.5, 2.0, 5.0, 10.0, 20.0])
def test_the_dominant_mode_covariance_is_the_spread_of_a_wide_mode(sd: float) -> None:
    """A Gaussian cloud as wide as or wider than the 5 m mode window: the mode's position
    sd is the cloud's (the window alone would report at most 2.5 m: 10 m sd -> 2.5 m)."""
    rng = np.random.default_rng(int(sd * 10))
    n = 20000
    p = np.column_stack([rng.normal(0, sd, n), rng.normal(0, sd, n), rng.normal(90, 5, n)])
    est = dominant_mode(p, np.zeros(n), radius_m=5.0)
    np.testing.assert_allclose(np.sqrt(np.diag(est.covariance)[:2]), sd, rtol=0.1)
    assert np.sqrt(est.covariance[2, 2]) == pytest.approx(5.0, rel=0.1)


def test_a_wide_mode_window_keeps_a_tight_neighbour_out() -> None:
    """Two tight modes 12 m apart: the heavier one's covariance is its own (0.5 m sd), the
    neighbour's particles do not widen it."""
    rng = np.random.default_rng(5)
    a = np.column_stack([rng.normal(0, 0.5, 600), rng.normal(0, 0.5, 600), np.full(600, 10.0)])
    b = np.column_stack([rng.normal(12, 0.5, 400), rng.normal(0, 0.5, 400), np.full(400, 10.0)])
    est = dominant_mode(np.vstack([a, b]), np.zeros(1000), radius_m=5.0)
    np.testing.assert_allclose(np.sqrt(np.diag(est.covariance)[:2]), 0.5, rtol=0.15)
    assert est.mass == pytest.approx(0.6, abs=0.01)


def test_the_published_spread_grows_while_predicting_without_volumes() -> None:
    """Prediction alone (no volume, no odometry) for 30 frames from a 0.3 m cloud: the
    filter's estimate covariance follows its particles' spread to ~20 m (the 5 m window
    alone held it below 2.5 m). No turn-arounds here: particles that turned back leave the
    mode's heading sector, so the cover of all particles would no longer be its spread."""
    pf = ParticleFilter(NO_TURN_AROUND, np.random.default_rng(7))
    pf.initialize(gps_xy=[0.0, 0.0], gps_cov=np.diag([1.0, 1.0]))
    pf.particles[:, :2] = np.random.default_rng(1).normal(0.0, 0.3, (4000, 2))
    pf.particles[:, 2] = 90.0
    pf.predict([1.5, 0.0, 0.0])
    for _ in range(30):
        pf.predict(None)
        est, cover = pf.estimate(), posterior_mean(pf.particles, pf.log_weights)
        sd, cover_sd = (np.sqrt(np.trace(e.covariance[:2, :2]) / 2) for e in (est, cover))
        assert 0.75 * cover_sd < sd < 1.25 * cover_sd
    assert sd > 15.0


def test_suggest_tile_grows_with_uncertainty() -> None:
    tight = suggest_tile(Estimate(np.array([1.0, 2.0, 0.0]), np.diag([0.25, 0.25, 1.0])))
    loose = suggest_tile(Estimate(np.array([1.0, 2.0, 0.0]), np.diag([100.0, 1.0, 1.0])))
    assert tight == ((1.0, 2.0), 16.0)
    assert loose[1] == pytest.approx(34.0)


def test_constant_velocity_without_odometry() -> None:
    pf = ParticleFilter(ParticleFilterConfig(num_particles=4000), np.random.default_rng(0))
    pf.initialize(gps_xy=[0.0, 0.0], gps_cov=np.diag([0.01, 0.01]))
    pf.particles[:, 2] = 90.0  # all heading east
    pf.predict([2.0, 0.0, 0.0])
    before = pf.mean().pose
    pf.predict(None)
    after = pf.mean().pose
    assert after[0] - before[0] == pytest.approx(2.0, abs=0.1)


def test_the_gps_course_weighs_the_particles_by_their_heading() -> None:
    """Half the particles head north, half south, no odometry: a course of 0 deg (20 deg
    sd) leaves the northbound ones the weight (their share by hand: the ratio of the two
    densities, 1 - 0.05 outlier mass against a Gaussian 9 sd away) and the estimate on
    them."""
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(2))
    pf.initialize(gps_xy=[0.0, 0.0], gps_cov=np.diag([1.0, 1.0]))
    pf.particles[:, :2] = 0.0
    pf.particles[:, 2] = np.where(np.arange(2000) < 1000, 0.0, 180.0)
    pf.velocity[:, 1] = 0.0
    heading0 = pf.particles[:, 2].copy()
    pf.predict(None, course=(0.0, 20.0))
    w = np.exp(pf.log_weights)
    north = w[heading0 == 0.0].sum()
    peak = 0.95 / (20 * np.sqrt(2 * np.pi)) + 0.05 / 360
    away = 0.95 * np.exp(-0.5 * 81.0) / (20 * np.sqrt(2 * np.pi)) + 0.05 / 360
    assert north == pytest.approx(peak / (peak + away), rel=1e-6)
    assert abs(yaw_difference(pf.estimate().pose[2], 0.0)) < 10.0


def test_a_diffuse_prediction_covers_its_particles() -> None:
    """Without odometry and before any GPS speed, one step spreads the particles along
    their heading over 0-15 m/s x 3.8 s: the prediction must be their cover (mean and
    covariance of all of them), so that the tile holds the camera and the gate passes a
    fix near it; a compact prediction stays the dominant mode. No turn-arounds (the
    share that turns back heads west, outside the mode's heading sector)."""
    pf = ParticleFilter(NO_TURN_AROUND, np.random.default_rng(3))
    pf.initialize(gps_xy=[0.0, 0.0], gps_cov=np.diag([0.01, 0.01]))
    pf.particles[:, :2] = 0.0
    pf.particles[:, 2] = 90.0  # all heading east, unknown speed
    pred = pf.predict(None, dt_s=3.8)
    mode = pf.estimate()
    assert mode.mass < 0.3  # a 5 m cluster of a ~57 m line
    cover = posterior_mean(pf.particles, pf.log_weights)
    np.testing.assert_allclose(pred.pose, cover.pose)
    np.testing.assert_allclose(pred.covariance, cover.covariance)
    (cx, _), half = suggest_tile(pred)
    inside = np.abs(pf.particles[:, 0] - cx) <= half
    assert inside.mean() > 0.99  # the tile holds (nearly) every particle ...
    # a camera at the line's far end from the mode, its fix there (6 m std): passes the
    # 0.999 gate against the cover
    fix, cov = np.array([0.0 if mode.pose[0] > 28.0 else 57.0, 0.0]), np.diag([36.0, 36.0])
    assert gps_nis(pred, fix, cov) < 13.8
    # the mode's own covariance is the line's spread about the mode, not the 5 m window's
    spread = np.average((pf.particles[:, 0] - mode.pose[0]) ** 2, weights=np.exp(pf.log_weights))
    assert mode.covariance[0, 0] == pytest.approx(spread, rel=0.05)
    # compact: one step of odometry keeps one mode, which is the prediction
    pf2 = ParticleFilter(ParticleFilterConfig(num_particles=4000), np.random.default_rng(4))
    pf2.initialize(gps_xy=[0.0, 0.0], gps_cov=np.diag([0.01, 0.01]))
    pf2.particles[:, :2] = 0.0
    pf2.particles[:, 2] = 90.0
    p2 = pf2.predict([2.0, 0.0, 0.0])
    m2 = pf2.estimate()
    assert m2.mass > 0.9
    np.testing.assert_allclose(p2.pose, m2.pose)


SPURIOUS = [(-20.0, 0.0), (-10.0, 15.0), (5.0, -15.0), (-25.0, -10.0), (10.0, 10.0), (-15.0, -18.0)]


def _spurious_peak_run(odometry: bool, gps_sd_m: float = 0.0, **config: float) -> np.ndarray:
    """A filter on a standing camera at the origin; each frame's volume puts 20x the mass
    of the camera's blob on a spurious peak elsewhere (another place every frame, as a
    volume's confident errors come), with a fix at the camera of ``gps_sd_m`` (0: none).
    Returns the position errors of the estimates."""
    grid = simulate.tile_grid((-8.0, 0.0), 24.0)
    cfg = ParticleFilterConfig(num_particles=2000, **config)
    pf = ParticleFilter(cfg, np.random.default_rng(6))
    pf.initialize(gps_xy=[0.0, 0.0], gps_cov=np.diag([0.04, 0.04]))
    pf.particles = np.column_stack(  # tracking: on the camera (the GPS prior is >= 15 m)
        [np.random.default_rng(7).normal(0.0, 0.3, (len(pf.particles), 2)),
         np.full(len(pf.particles), 90.0)]
    )  # fmt: skip
    pf.velocity[:, 0] = 0.0
    err = []
    for xy in SPURIOUS:
        blobs = [simulate.Blob((0.0, 0.0, 90.0)), simulate.Blob((*xy, 90.0), weight=20.0)]
        lik = VolumeLikelihood(simulate.blob_volume(grid, K, blobs), grid)
        pf.predict([0.0, 0.0, 0.0] if odometry else None, dt_s=0.5)
        fix = ([0.0, 0.0], np.eye(2) * gps_sd_m**2) if gps_sd_m else (None, None)
        err.append(float(np.hypot(*pf.update(lik, *fix).pose[:2])))
    return np.array(err)


def test_injected_samples_carry_only_the_lost_share() -> None:
    """With odometry, recovery samples drawn from the volume stand for ``kidnap_prior`` of
    the prior, uniform over the tile (importance weight uniform / sampling density): a
    confident peak elsewhere does not pull a filter whose prediction the volume explains
    (bench_faults Helsinki clean, tiny_v3 epoch 14: filtered PR@5m 85.8 -> 100; the
    filter had followed the per-frame volumes 27 m back along a street). Evidence that
    persists still wins (the kidnapping tests). The same after constant-velocity steps
    without a fix, with ``kidnap_prior_velocity`` (bench_global walk204 without odometry:
    one volume's peak 9 m away had captured a right lock). With fixes the samples keep the
    average weight and the fix weighs them: a 3 m fix holds the filter (a 5 m one lets
    three of the six peaks, 14-23 m away, take it for a frame: the price of letting the
    images correct the constant-velocity guess, bench_faults' no_odom)."""
    assert np.all(_spurious_peak_run(odometry=True) < 1.0)
    assert np.all(_spurious_peak_run(odometry=True, gps_sd_m=5.0) < 1.0)
    assert np.all(_spurious_peak_run(odometry=False) < 1.0)
    assert np.all(_spurious_peak_run(odometry=False, gps_sd_m=3.0) < 1.0)


def test_the_first_update_weighs_injected_samples_as_a_kidnapping() -> None:
    """The first update after ``initialize`` (no motion step yet) with a fix: the injected
    samples carry ``kidnap_prior_velocity``, as after a constant-velocity step without a
    fix, not the average weight that constant-velocity steps of a filter with fixes give
    them. A volume with two equal blobs 15 m apart and a fix 2 m from the camera's: the
    posterior is the camera's blob (the fix is nearer), and so must every seed's estimate
    be; with the average weight the few injected samples on the other blob took half of
    the seeds there (bench_faults' Helsinki feature-poor walk: the filter started on such
    a place, its gate refused 70 fixes, and it was 90 m off until a relocalization)."""
    grid = simulate.tile_grid((-8.0, 0.0), 24.0)
    blobs = [simulate.Blob((0.0, 0.0, 90.0)), simulate.Blob((-15.0, 0.0, 270.0))]
    lik = VolumeLikelihood(simulate.blob_volume(grid, K, blobs), grid)
    fix = (np.array([2.0, 1.0]), np.eye(2) * 49.0)
    for seed in range(6):
        pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(seed))
        pf.initialize(lik, *fix)
        est = pf.update(lik, *fix)
        assert pf.injected > 0
        assert np.hypot(*est.pose[:2]) < 1.0, (seed, est.pose)


def test_injection_weights_are_neutral_on_a_flat_volume() -> None:
    """On a uniform volume the sampling density is the uniform: injected samples get the
    average prior weight, exactly as without the correction."""
    grid = simulate.tile_grid((0.0, 0.0), 16.0)
    flat = np.full((K, grid.height, grid.width), -np.log(K * grid.height * grid.width))
    lik = VolumeLikelihood(flat.astype(np.float32), grid)
    poses = lik.sample(100, np.random.default_rng(0))
    from filters.particle import _uniform_over_sampler

    np.testing.assert_allclose(_uniform_over_sampler(lik, poses), 0.0, atol=1e-4)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("num_particles", 7, "num_particles must be >= 100"),
        ("inject_max", 1.5, r"inject_max must be in \[0, 1\]"),
        ("inject_fraction", 0.5, "must not exceed inject_max"),
        ("mode_radius_m", 0.0, "mode_radius_m must be > 0"),
        ("gps_inflation", 0.5, "gps_inflation must be >= 1"),
    ],
)
def test_config_rejects_out_of_range_values(field: str, value: float, message: str) -> None:
    assert ParticleFilterConfig(num_particles=100).num_particles == 100  # the bound itself
    with pytest.raises(ConfigError, match=message):
        ParticleFilterConfig(**{field: value})


def _straight_track(volume_at, gps_at, n: int = 20, seed: int = 0) -> np.ndarray:
    """A camera driving east at 1 m per frame (perfect odometry), each frame's volume on a
    tile around its GPS fix, tempered as ``localize`` tempers it (``likelihood_temperature``
    of ``SequentialConfig``): the filter's estimates ``[n x 3]``."""
    from filters.likelihood import LikelihoodConfig
    from rho_track.pipeline.sequential import SequentialConfig

    tempered = LikelihoodConfig(temperature=SequentialConfig().likelihood_temperature)
    truth = np.array([[float(i), 0.0, 90.0] for i in range(n)])
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(seed))
    cov = np.diag([3.0**2, 3.0**2])
    out = []
    for i in range(n):
        fix = gps_at(truth[i], i)
        grid = simulate.tile_grid(fix, 32.0)
        lik = VolumeLikelihood(volume_at(grid, truth[i]), grid, tempered)
        if i == 0:
            pf.initialize(lik, fix, cov)
        else:
            pf.predict(np.array([1.0, 0.0, 0.0]))
        out.append(pf.update(lik, fix, cov).pose)
    return np.stack(out)


def test_a_flat_weak_volume_leaves_the_filter_on_good_gps() -> None:
    """Volumes that are nearly uniform (90 % of the mass), their weak peak (4.7 nats above
    uniform, 1.6 tempered) 15 m north of the camera, and GPS fixes with 2 m of noise (3 m
    stated): the filter follows the GPS, not the peak. (Untempered, the peak wins: the
    filter sits 12 m off from frame 3 on.)"""
    rng = np.random.default_rng(3)

    def weak(grid, t):
        false = simulate.Blob((t[0], t[1] + 15.0, 90.0), 3.0, 10.0)
        return simulate.blob_volume(grid, K, [false], background=0.9)

    est = _straight_track(weak, lambda t, i: t[:2] + rng.normal(0, 2.0, 2))
    truth_x = np.arange(20.0)
    err = np.hypot(est[:, 0] - truth_x, est[:, 1])
    assert np.median(err[5:]) < 3.0 and err[5:].max() < 6.0
    assert np.all(np.abs(est[5:, 1] - 15.0) > 9.0)  # never on the false peak


def test_a_sharp_right_volume_overrules_biased_gps() -> None:
    """Sharp volumes at the truth (10.8 nats above uniform, 3.6 tempered) and GPS fixes
    biased 10 m east (3 m stated): the filter follows the volumes, not the fixes."""

    def sharp(grid, t):
        return simulate.blob_volume(grid, K, [simulate.Blob((t[0], t[1], 90.0), 0.7, 4.0)])

    est = _straight_track(sharp, lambda t, i: t[:2] + np.array([10.0, 0.0]))
    err = np.hypot(est[:, 0] - np.arange(20.0), est[:, 1])
    assert np.median(err[3:]) < 1.0 and err[3:].max() < 2.0


def _street_run(seed: int, flip: float, **overrides: object) -> np.ndarray:
    """A camera walking east along a straight street at 1 m per frame (perfect odometry).
    Each volume is a ridge along the street (a featureless road says where across it the
    camera is, not where along it) in both headings, the camera's (90 deg) and the one
    opposite (a panorama of a symmetric street); a weak blob marks the camera. On frames
    10-19 the opposite heading holds ``flip`` times the mass, as the model's volumes did
    on the benchmark's straight streets. Returns the estimates' yaw errors (deg)."""
    pf = ParticleFilter(
        ParticleFilterConfig(**{"num_particles": 2000, **overrides}), np.random.default_rng(seed)
    )
    truth = np.array([[float(i), 0.0, 90.0] for i in range(40)])
    out = []
    for i, t in enumerate(truth):
        f = flip if 10 <= i < 20 else 1.0
        if i == 0:
            grid = simulate.tile_grid(t[:2], 24.0)
        else:
            centre, half = suggest_tile(pf.predict(np.array([1.0, 0.0, 0.0])))
            grid = simulate.tile_grid(centre, half)
        blobs = [simulate.Blob((t[0], t[1], 90.0), 2.0, 5.0)]
        for x in np.arange(grid.x0, grid.x0 + grid.width * grid.resolution, 2.0):
            blobs += [simulate.Blob((x, t[1], 90.0), 1.0, 5.0, 0.1),
                      simulate.Blob((x, t[1], 270.0), 1.0, 5.0, 0.1 * f)]  # fmt: skip
        blobs.append(simulate.Blob((t[0], t[1], 270.0), 2.0, 5.0, f))
        lik = VolumeLikelihood(simulate.blob_volume(grid, K, blobs), grid)
        if i == 0:
            pf.initialize(lik, t[:2], np.diag([1.0, 1.0]))
            pf.particles[:, 2] = np.random.default_rng(seed).normal(90.0, 3.0, len(pf.particles))
        out.append(pf.update(lik).pose)
    return simulate.yaw_errors(np.stack(out), truth)


@pytest.mark.parametrize(
    ("seed", "flip", "old"),
    [(0, 5.0, {"kidnap_prior": 0.3}), (2, 5.0, {"kidnap_prior": 0.3}), (1, 10.0, {}),
     (2, 10.0, {}), (0, 20.0, {}), (1, 20.0, {})],
)  # fmt: skip
def test_odometry_holds_the_heading_where_volumes_prefer_the_opposite(
    seed: int, flip: float, old: dict[str, float]
) -> None:
    """Ten frames whose volumes prefer the heading 180 deg away do not turn a filter whose
    odometry says the camera went straight on (walk202 and drive300 of ``bench_global``
    turned 180 deg and ended 36 and 46 m off). Two parts hold it, each shown needed:
    the injected samples together carry ``kidnap_prior`` of the prior, not the share
    they replace (``old``: as much as ``inject_max`` when the fit drops), and samples
    injected within ``turn_gate_m`` of the prediction with another heading are dropped
    (at 10x and 20x the opposite heading wins without that)."""
    assert np.all(_street_run(seed, flip) < 10.0)
    assert np.max(_street_run(seed, flip, **old, turn_gate_m=0.0)) > 170.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_filter_learns_its_odometrys_scale_and_a_new_one_adopts_it(seed: int) -> None:
    """Odometry 8 % long: after 60 frames with GPS the particles' scale belief is within
    1 % of 1 / 1.08 and narrower than the relocalizer's ``inherit_scale_max_sd``; a
    filter that adopts it draws its particles' scales from N(mean, sd)."""
    from rho_track.pipeline.relocalize import RelocalizeConfig

    rng = np.random.default_rng(seed)
    truth = simulate.trajectory(60, rng, step_m=3.0)
    deltas = simulate.drifting_odometry(truth, rng, scale_bias=0.08)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (60, 2))
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(seed + 1))
    assert pf.odometry_scale_belief() == (1.0, 0.0)  # not started
    for i in range(60):
        if i == 0:
            grid = simulate.tile_grid(gps[0], 32.0)
        else:
            grid = simulate.tile_grid(*suggest_tile(pf.predict(deltas[i - 1])))
        lik = VolumeLikelihood(simulate.frame_volume(grid, K, truth[i], rng), grid)
        if i == 0:
            pf.initialize(lik, gps[0], GPS_COV)
        pf.update(lik, gps[i], GPS_COV)
    mean, sd = pf.odometry_scale_belief()
    w = np.exp(pf.log_weights) / np.exp(pf.log_weights).sum()
    assert mean == pytest.approx(float(w @ pf.scale))
    assert sd == pytest.approx(float(np.sqrt(w @ (pf.scale - mean) ** 2)))
    assert abs(mean - 1 / 1.08) < 0.01 and sd < RelocalizeConfig().inherit_scale_max_sd
    new = ParticleFilter(ParticleFilterConfig(num_particles=4000), np.random.default_rng(9))
    new.initialize(None, gps[-1], GPS_COV)
    assert np.std(new.scale) == pytest.approx(0.05, rel=0.1)  # the prior
    new.adopt_odometry_scale(mean, 0.02)
    assert np.mean(new.scale) == pytest.approx(mean, abs=3 * 0.02 / np.sqrt(4000))
    assert np.std(new.scale) == pytest.approx(0.02, rel=0.1)


def _parallel_street_run(seed: int, **overrides: object) -> np.ndarray:
    """A camera driving north at 2 m per frame (odometry exact), a filter locked on the
    parallel street 30 m west (all its particles there, heading right). Each frame's score
    field (``simulate.score_volume``, shared by the tiles) has the camera's peak and a
    weaker one (0.3 of it) on the filter's street; the filter's tile is its own
    (``suggest_tile``, 16 m half-size: the camera's street is off it), the GPS fix's tile
    (32 m, on the fix) is given as ``proposal``. The fixes (3 m noise, 15 m stated: a
    phone's) pass the gate of a filter 30 m off. Returns the estimates' errors (m)."""
    pf = ParticleFilter(
        ParticleFilterConfig(**{"num_particles": 2000, **overrides}), np.random.default_rng(seed)
    )
    truth = np.array([[0.0, 2.0 * i, 0.0] for i in range(16)])
    wrong = truth + np.array([-30.0, 0.0, 0.0])
    rng = np.random.default_rng(seed + 10)
    err = []
    for i, t in enumerate(truth):
        w = 0.3 if i < 3 else 0.03  # the streets' look-alike part ends after three frames
        blobs = [simulate.Blob(tuple(t), 1.5, 6.0), simulate.Blob(tuple(wrong[i]), 1.5, 6.0, w)]
        if i == 0:
            grid = simulate.tile_grid(wrong[0, :2], 16.0)
            vol, ev = simulate.score_volume(grid, K, [blobs[1]], background=1e-9)
            pf.initialize(VolumeLikelihood(vol, grid, log_evidence=ev), wrong[0, :2], np.eye(2))
        else:
            grid = simulate.tile_grid(*suggest_tile(pf.predict(np.array([2.0, 0.0, 0.0]))))
        cfg = LikelihoodConfig(temperature=3.0)
        lik = _scored(grid, blobs, cfg)
        fix = t[:2] + rng.normal(0, 3.0, 2)
        g_lik = _scored(simulate.tile_grid(fix, 32.0), blobs, cfg)
        est = pf.update(lik, fix, np.eye(2) * 15.0**2, g_lik)
        err.append(float(np.hypot(*(est.pose[:2] - t[:2]))))
    return np.array(err)


def _scored(grid, blobs, config: LikelihoodConfig) -> VolumeLikelihood:
    vol, ev = simulate.score_volume(grid, K, blobs, background=1e-9)
    return VolumeLikelihood(vol, grid, config, ev)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_filter_on_the_wrong_street_moves_to_the_gps_tiles_evidence(seed: int) -> None:
    """Recovery samples drawn from the GPS tile of a fix that passed the gate are weighed
    by that tile's volume where the filter's own tile does not reach
    (``weigh_on_gps_tile``): the camera's street,
    30 m from where the filter is locked, wins within a few frames (its peak is 1.2 nats
    per frame, tempered, above the filter's street, against the ``kidnap_prior`` share of
    the samples). Weighed by the floor of the filter's tile, as before, the samples on the
    camera's street are worth nothing and the filter stays 30 m off (bench_faults'
    feature-poor dashcam walk: locked on a crossing street for 23 frames while the
    per-frame poses were right, filtered PR@5m 79.2; 97.5 with it)."""
    err = _parallel_street_run(seed)
    assert err[-6:].max() < 4.0, err.round(1)  # on the camera's street, not 30 m off
    stuck = _parallel_street_run(seed, weigh_on_gps_tile=False)
    assert stuck.min() > 25.0, stuck.round(1)
