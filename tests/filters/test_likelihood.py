from __future__ import annotations

import numpy as np
import pytest

from filters import LikelihoodConfig, VolumeLikelihood, gps_log_likelihood, simulate
from filters.likelihood import cell_poses


def _random_volume(rng: np.random.Generator, k: int = 16, n: int = 20):
    grid = simulate.tile_grid((3.0, -7.0), n * simulate.RES / 2)
    raw = rng.normal(0, 3, (k, n, n))
    vol = raw - np.log(np.exp(raw).sum())
    return grid, vol.astype(np.float32)


def test_interpolation_equals_the_volume_at_cell_poses() -> None:
    rng = np.random.default_rng(0)
    grid, vol = _random_volume(rng)
    eps = 1e-3
    lik = VolumeLikelihood(vol, grid, LikelihoodConfig(outlier_weight=eps))
    poses = cell_poses(grid, vol.shape[0])
    got = lik.log_likelihood(poses.reshape(-1, 3)).reshape(vol.shape)
    want = np.logaddexp(np.log1p(-eps) + vol.astype(np.float64), np.log(eps / vol.size))
    np.testing.assert_allclose(got, want, atol=1e-5)
    # the floor only matters far below the peak: high cells are the volume itself
    high = vol > vol.max() - 3
    np.testing.assert_allclose(got[high], vol[high], atol=2e-3)


def test_interpolation_is_trilinear_and_circular_in_yaw() -> None:
    rng = np.random.default_rng(1)
    grid, vol = _random_volume(rng, k=16)
    lik = VolumeLikelihood(vol, grid, LikelihoodConfig(outlier_weight=1e-12))
    step = 360.0 / 16
    xy = grid.pixel_to_world((5.0, 7.0))
    # between bin 15 (337.5 deg) and bin 0 (0 deg): the average of both, both sides of 360
    mid = lik.log_likelihood([[xy[0], xy[1], 360.0 - step / 2]])[0]
    assert mid == pytest.approx(0.5 * (vol[15, 7, 5] + vol[0, 7, 5]), abs=1e-4)
    for yaw in (10.0, 359.0, 0.0):
        a = lik.log_likelihood([[xy[0], xy[1], yaw]])[0]
        b = lik.log_likelihood([[xy[0], xy[1], yaw + 360.0]])[0]
        c = lik.log_likelihood([[xy[0], xy[1], yaw - 720.0]])[0]
        assert a == pytest.approx(b, abs=1e-9) and a == pytest.approx(c, abs=1e-9)
    # halfway between pixel centres in u and v: bilinear average of four cells
    q = grid.pixel_to_world((5.5, 7.5))
    got = lik.log_likelihood([[q[0], q[1], 3 * step]])[0]
    assert got == pytest.approx(float(vol[3, 7:9, 5:7].mean()), abs=1e-4)
    # linear along the line between two cells
    for t in (0.25, 0.6):
        q = grid.pixel_to_world((5.0 + t, 7.0))
        got = lik.log_likelihood([[q[0], q[1], 0.0]])[0]
        assert got == pytest.approx((1 - t) * vol[0, 7, 5] + t * vol[0, 7, 6], abs=1e-4)


def test_finite_floor_outside_the_tile_and_inputs_untouched() -> None:
    rng = np.random.default_rng(2)
    grid, vol = _random_volume(rng)
    vol[0, 0, 0] = -np.inf
    before = vol.copy()
    lik = VolumeLikelihood(vol, grid)
    far = np.array([[grid.x0 - 50.0, grid.y0, 0.0], [grid.x0 + 1e4, grid.y0 - 1e4, 90.0]])
    out = lik.log_likelihood(far)
    assert np.all(out == lik.floor) and np.isfinite(lik.floor)
    corner = lik.log_likelihood([[grid.x0, grid.y0, 0.0]])
    assert np.isfinite(corner).all() and corner[0] >= lik.floor
    np.testing.assert_array_equal(vol, before)
    # inside the tile nothing falls below the floor
    inside = lik.log_likelihood(cell_poses(grid, vol.shape[0]).reshape(-1, 3))
    assert inside.min() >= lik.floor - 1e-9


def test_temperature_flattens_and_renormalizes() -> None:
    rng = np.random.default_rng(3)
    grid, vol = _random_volume(rng)
    lik = VolumeLikelihood(vol, grid, LikelihoodConfig(temperature=2.0))
    t = lik.volume.astype(np.float64)
    assert np.exp(t).sum() == pytest.approx(1.0, rel=1e-4)
    np.testing.assert_allclose(t - t.max(), (vol - vol.max()) / 2.0, atol=1e-4)


def test_modes_find_the_blobs_with_their_covariances() -> None:
    grid = simulate.tile_grid((0.0, 0.0), 20.0)
    blobs = [
        simulate.Blob((3.2, -4.1, 350.0), sigma_m=1.2, sigma_deg=6.0, weight=1.0),
        simulate.Blob((-9.0, 8.0, 120.0), sigma_m=0.8, sigma_deg=4.0, weight=0.4),
    ]
    vol = simulate.blob_volume(grid, 72, blobs, background=1e-4)
    modes = VolumeLikelihood(vol, grid).modes(k=3, window_m=5.0, window_deg=30.0)
    assert len(modes) == 2  # the flat background has no mode within mode_nats of the peak
    for m, b in zip(modes, blobs, strict=True):
        assert np.hypot(*(m.pose[:2] - b.pose[:2])) < 0.1
        assert abs((m.pose[2] - b.pose[2] + 180) % 360 - 180) < 0.5
        sd = np.sqrt(np.diag(m.covariance))
        assert sd[0] == pytest.approx(b.sigma_m, rel=0.15)
        assert sd[1] == pytest.approx(b.sigma_m, rel=0.15)
        assert sd[2] == pytest.approx(b.sigma_deg, rel=0.15)
    assert modes[0].log_weight > modes[1].log_weight
    assert modes[0].log_weight == pytest.approx(np.log(1 / 1.4), abs=0.02)  # blob mass


def test_samples_follow_the_volume_and_density_matches() -> None:
    grid = simulate.tile_grid((0.0, 0.0), 16.0)
    vol = simulate.blob_volume(grid, 64, [simulate.Blob((2.0, 1.0, 45.0), 1.5, 8.0)], 1e-4)
    lik = VolumeLikelihood(vol, grid)
    s = lik.sample(20000, np.random.default_rng(4))
    assert np.mean(s[:, 0]) == pytest.approx(2.0, abs=0.05)
    assert np.std(s[:, 1]) == pytest.approx(1.5, rel=0.05)
    dens = lik.sample_log_density(s)
    assert np.isfinite(dens).all()
    # density integrates to ~1 over the tile: mean of 1/q under q equals the support volume
    x0, y0, x1, y1 = grid.extent
    u = np.random.default_rng(5).uniform([x0, y0, 0], [x1, y1, 360], (200000, 3))
    integral = np.mean(np.exp(lik.sample_log_density(u))) * (x1 - x0) * (y1 - y0) * 360
    assert integral == pytest.approx(1.0, rel=0.03)


def test_gps_likelihood_is_bounded_for_a_jump() -> None:
    cov = np.diag([4.0, 4.0])
    at = gps_log_likelihood([[0.0, 0.0]], [0.0, 0.0], cov)[0]
    far = gps_log_likelihood([[100.0, 0.0], [1000.0, 0.0]], [0.0, 0.0], cov)
    assert at > far[0]
    assert far[0] == pytest.approx(far[1]) and np.isfinite(far).all()


def test_uniform_log_ml_is_the_log_mean_score_over_the_cells() -> None:
    """What a filter without a view of the map is credited with in the relocalization
    test: brute force over every cell of a tempered volume with a log-evidence offset."""
    rng = np.random.default_rng(3)
    grid, vol = _random_volume(rng)
    for temperature, log_ev in ((1.0, 0.0), (3.0, 41.5)):
        lik = VolumeLikelihood(
            vol + 7.0, grid, LikelihoodConfig(temperature=temperature, outlier_weight=1e-6), log_ev
        )
        scores = lik.log_score(cell_poses(grid, vol.shape[0]).reshape(-1, 3))
        want = float(np.log(np.mean(np.exp(scores - scores.max())))) + scores.max()
        assert lik.uniform_log_ml == pytest.approx(want, abs=1e-4)
        # and a filter concentrated on the peak scores above it
        assert scores.max() > lik.uniform_log_ml + 1.0


def test_modes_near_an_estimate_find_the_weak_local_peak() -> None:
    """The smoother's local mode: a peak 10^6 times lighter than the global one, and below the
    global mode_nats cut, is found when the search keeps to a region around it; a region
    without any cell of the tile gives nothing."""
    grid = simulate.tile_grid((0.0, 0.0), 20.0)
    strong = simulate.Blob((8.0, 8.0, 90.0), sigma_m=1.0, sigma_deg=6.0, weight=1.0)
    weak = simulate.Blob((-6.0, -5.0, 200.0), sigma_m=1.0, sigma_deg=6.0, weight=1e-6)
    lik = VolumeLikelihood(simulate.blob_volume(grid, 72, [strong, weak], 1e-12), grid)
    assert all(np.hypot(*(m.pose[:2] - weak.pose[:2])) > 5 for m in lik.modes(3))
    (m,) = lik.modes(1, near=((-4.0, -4.0, 210.0), 4.0, 30.0))
    assert np.hypot(*(m.pose[:2] - weak.pose[:2])) < 0.2
    assert abs((m.pose[2] - 200.0 + 180) % 360 - 180) < 1.0
    assert m.log_weight == pytest.approx(np.log(1e-6), abs=0.05)
    for other in lik.modes(1, near=((-4.0, -4.0, 30.0), 4.0, 30.0)):  # the yaw is kept to
        assert abs((other.pose[2] - 30.0 + 180) % 360 - 180) <= 30.0 + 1.0
    assert lik.modes(1, near=((200.0, 0.0, 0.0), 4.0, 30.0)) == []


def _scored(grid, blobs) -> VolumeLikelihood:
    vol, log_ev = simulate.score_volume(grid, 32, blobs)
    return VolumeLikelihood(vol, grid, LikelihoodConfig(temperature=3.0), log_ev)


def test_off_its_tile_a_volume_reads_the_other_tiles_score_on_its_own_scale() -> None:
    """``log_likelihood_beside``: on its own tile a volume's log-likelihood; off it, on the
    other tile of the same frame, the other's score shifted by this volume's offset (so
    ``+ offset`` is the frame's score there, as on the other tile); on neither, the floor.
    The score field is shared (``simulate.score_volume``), so the other tile's reading
    must equal what this volume would read at the same pose had its tile reached there:
    checked against a third, large tile of the same frame."""
    blobs = [
        simulate.Blob((0.0, 0.0, 90.0), 1.5, 8.0),
        simulate.Blob((30.0, 4.0, 0.0), 1.5, 8.0, 0.5),
    ]
    small = _scored(simulate.tile_grid((0.0, 0.0), 12.0), blobs)
    gps = _scored(simulate.tile_grid((28.0, 0.0), 20.0), blobs)
    large = _scored(simulate.tile_grid((10.0, 0.0), 48.0), blobs)
    on_small = np.array([[0.0, 0.0, 90.0], [5.0, -3.0, 45.0]])
    on_gps = np.array([[30.0, 4.0, 0.0], [40.0, -10.0, 180.0], [26.0, 2.0, 5.0]])
    on_neither = np.array([[0.0, 60.0, 0.0], [-40.0, 0.0, 90.0]])
    assert small.contains(on_small).all() and not small.contains(on_gps).any()
    assert gps.contains(on_gps).all() and not gps.contains(on_neither).any()

    np.testing.assert_allclose(
        small.log_likelihood_beside(gps, on_small), small.log_likelihood(on_small)
    )
    beside = small.log_likelihood_beside(gps, on_gps)
    np.testing.assert_allclose(beside + small.offset, gps.log_score(on_gps), rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        beside + small.offset, large.log_score(on_gps), rtol=0, atol=0.05
    )  # the frame's score, whichever tile reads it (up to the floor mixture)
    assert beside[0] > small.floor + 5.0  # the second blob: far above "nothing here"
    np.testing.assert_allclose(small.log_likelihood_beside(gps, on_neither), small.floor)
