"""SUM split + undistort: exact geometry of the equirectangular -> pinhole remap."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track import camera


def _angle_panorama(w: int = 720, h: int = 360) -> np.ndarray:
    """A float panorama whose channels hold each pixel's azimuth (cos, sin) and elevation."""
    az, el = camera.equirect_pixel_to_angles(*np.meshgrid(np.arange(w), np.arange(h)), w, h)
    a = np.radians(az)
    return np.stack([np.cos(a), np.sin(a), el], -1).astype(np.float32)


@pytest.mark.parametrize("yaw", [0.0, 120.0, 240.0, 33.0])
def test_pinhole_view_rays_hit_the_right_panorama_pixels(yaw) -> None:
    pano = _angle_panorama()
    view, K = camera.pinhole_from_equirect(pano, (129, 97), 120.0, yaw)
    xs, ys = np.meshgrid(np.arange(129), np.arange(97))
    dx, dy = (xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]
    az = yaw + np.degrees(np.arctan2(dx, 1.0))
    el = np.degrees(np.arctan2(-dy, np.hypot(dx, 1.0)))
    got_az = np.degrees(np.arctan2(view[..., 1], view[..., 0]))
    # bilinear interpolation of cos/sin over 0.5 deg pixels: error well below a pixel
    assert np.max(np.abs((got_az - az + 180) % 360 - 180)) < 0.05
    assert np.max(np.abs(view[..., 2] - el)) < 0.05
    assert K[0, 0] == pytest.approx(64.5 / np.tan(np.radians(60)))  # edge-to-edge FoV


def test_heading_looks_at_the_seam_between_the_centre_columns() -> None:
    col, row = camera.angles_to_equirect_pixel(0.0, 0.0, 1024, 512)
    assert (col, row) == (511.5, 255.5)
    col, _ = camera.angles_to_equirect_pixel(-180.0, 0.0, 1024, 512)
    assert col == -0.5  # column 0 starts at -180 deg (behind the camera)
    az, el = camera.equirect_pixel_to_angles(col, row, 1024, 512)
    assert (float(az), float(el)) == (-180.0, 0.0)


def test_rolling_the_panorama_by_a_third_permutes_the_three_views() -> None:
    rng = np.random.default_rng(0)
    pano = rng.integers(0, 255, (120, 360, 3), dtype=np.uint8)
    a = camera.split_panorama(pano, 3, (64, 48))
    # turning the camera 120 deg clockwise moves the scene left by W/3 columns
    rolled = np.roll(pano, -120, axis=1)
    b = camera.split_panorama(rolled, 3, (64, 48))
    for i in range(3):  # equal up to float rounding of the remap tables (1 grey level)
        diff = np.abs(b.views[i].astype(int) - a.views[(i + 1) % 3])
        assert diff.max() <= 1 and diff.mean() < 0.01
    assert a.yaws_deg == (0.0, 120.0, 240.0)


@pytest.mark.parametrize(("n", "fov"), [(3, 120.0), (4, 90.0), (6, 60.0), (9, 40.0)])
def test_split_into_n_views(n, fov) -> None:
    sv = camera.split_panorama(np.zeros((64, 128, 3), np.uint8), n, (32, 24))
    assert len(sv.views) == n
    assert 2 * np.degrees(np.arctan(16 / sv.K[0, 0])) == pytest.approx(fov)


def test_undistort_identity_without_distortion() -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    K = camera.pinhole_K(64, 48, 90.0)
    out, newK = camera.undistort_pinhole(img, K, [0, 0, 0, 0], (64, 48), 90.0)
    np.testing.assert_allclose(newK, K)
    assert np.abs(out.astype(int) - img).max() <= 1
