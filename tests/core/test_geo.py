from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from rho_track import geo
from rho_track.errors import GeoError

ORIGINS = [(60.17, 24.94, 0.0), (48.13, 10.07, 520.0), (-33.9, 151.2, 30.0), (0.0, 0.0, 0.0)]


@pytest.mark.parametrize("origin", ORIGINS)
def test_enu_matches_pymap3d_within_a_millimetre_at_5km(origin) -> None:
    rng = np.random.default_rng(1)
    frame = geo.LocalFrame(*origin)
    # points up to 5 km away (and 20 km for good measure), altitudes -50..300 m
    for radius in (5_000.0, 20_000.0):
        xyz = np.column_stack(
            [
                rng.uniform(-radius, radius, 200),
                rng.uniform(-radius, radius, 200),
                rng.uniform(-50, 300, 200),
            ]
        )
        lat, lon, alt = pymap3d.enu2geodetic(xyz[:, 0], xyz[:, 1], xyz[:, 2], *origin)
        ours = frame.to_enu(lat, lon, alt)
        assert np.max(np.abs(ours - xyz)) < 1e-3
        la, lo, al = frame.from_enu(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        assert np.max(np.abs(la - lat)) < 1e-9 and np.max(np.abs(lo - lon)) < 1e-9
        assert np.max(np.abs(al - alt)) < 1e-3


def test_ecef_matches_pymap3d_and_round_trips() -> None:
    rng = np.random.default_rng(2)
    lat, lon, alt = (
        rng.uniform(-89, 89, 500),
        rng.uniform(-180, 180, 500),
        rng.uniform(-100, 9000, 500),
    )
    ecef = geo.geodetic_to_ecef(lat, lon, alt)
    ref = np.column_stack(pymap3d.geodetic2ecef(lat, lon, alt))
    assert np.max(np.abs(ecef - ref)) < 1e-6
    la, lo, al = geo.ecef_to_geodetic(ecef)
    assert np.max(np.abs(la - lat)) < 1e-10
    assert np.max(np.abs(geo.yaw_difference(lo, lon))) < 1e-10
    assert np.max(np.abs(al - alt)) < 1e-5


def test_flat_earth_would_fail_the_same_check() -> None:
    """The test above is discriminative: an equirectangular approximation errs by metres."""
    frame = geo.LocalFrame(60.17, 24.94)
    _lat, lon, _ = frame.from_enu(5000.0, 5000.0)
    r = 6371000.0
    flat_x = np.radians(lon - 24.94) * r * np.cos(np.radians(60.17))
    assert abs(flat_x - 5000.0) > 1.0


def test_origin_maps_to_zero_and_north_is_plus_y() -> None:
    frame = geo.LocalFrame(60.17, 24.94)
    np.testing.assert_allclose(frame.to_enu(60.17, 24.94), 0.0, atol=1e-9)
    x, y, _ = frame.to_enu(60.171, 24.94)
    assert abs(x) < 1e-6 and 110 < y < 112  # 0.001 deg of latitude ~ 111.4 m
    x, y, _ = frame.to_enu(60.17, 24.941)
    assert 55 < x < 56 and abs(y) < 1e-2


def test_yaw_conventions_round_trip() -> None:
    yaw = np.linspace(0, 359.9, 1000)
    np.testing.assert_allclose(geo.enu_angle_to_yaw(geo.yaw_to_enu_angle(yaw)), yaw, atol=1e-9)
    # north = +y, east = +x; ENU angle of north is +90 deg
    np.testing.assert_allclose(
        geo.yaw_to_direction([0, 90, 180, 270]), [[0, 1], [1, 0], [0, -1], [-1, 0]], atol=1e-12
    )
    np.testing.assert_allclose(geo.yaw_to_enu_angle([0, 90]), [np.pi / 2, 0.0], atol=1e-12)
    assert geo.wrap_yaw(-1e-14) == 0.0 and geo.wrap_yaw(-90) == 270.0 and geo.wrap_yaw(720.5) == 0.5
    assert geo.yaw_error(359.0, 1.0) == pytest.approx(2.0)
    assert geo.yaw_difference(10.0, 350.0) == pytest.approx(20.0)
    assert geo.circular_mean_yaw([350.0, 10.0]) == pytest.approx(0.0, abs=1e-9)


def test_compose_between_round_trip_and_agree_with_gtsam() -> None:
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(3)
    a = np.column_stack([rng.uniform(-100, 100, (50, 2)), rng.uniform(0, 360, 50)])
    b = np.column_stack([rng.uniform(-100, 100, (50, 2)), rng.uniform(0, 360, 50)])
    d = geo.between(a, b)
    np.testing.assert_allclose(geo.compose(a, d)[:, :2], b[:, :2], atol=1e-9)
    assert np.max(geo.yaw_error(geo.compose(a, d)[:, 2], b[:, 2])) < 1e-9
    for i in range(50):
        ga = gtsam.Pose2(*geo.to_gtsam_xyt(a[i]))
        gb = gtsam.Pose2(*geo.to_gtsam_xyt(b[i]))
        rel = ga.between(gb)
        # GTSAM: body x forward, y left, theta counter-clockwise; ours: dyaw clockwise
        np.testing.assert_allclose([rel.x(), rel.y()], d[i, :2], atol=1e-9)
        assert geo.yaw_error(-np.degrees(rel.theta()), d[i, 2]) < 1e-9
        np.testing.assert_allclose(
            geo.from_gtsam_xyt([gb.x(), gb.y(), gb.theta()])[:2], b[i, :2], atol=1e-9
        )


def test_moving_forward_heading_east_increases_x() -> None:
    p = geo.compose([0.0, 0.0, 90.0], [2.0, 1.0, 10.0])
    np.testing.assert_allclose(p, [2.0, 1.0, 100.0], atol=1e-12)  # left of east is north


def test_extent_check() -> None:
    frame = geo.LocalFrame(60.17, 24.94)
    frame.check_extent([[100.0, 200.0]])
    with pytest.raises(GeoError, match="25 km"):
        frame.check_extent([[30_000.0, 0.0]])
    with pytest.raises(GeoError, match="NaN"):
        frame.check_extent([[np.nan, 0.0]])
    with pytest.raises(GeoError):
        geo.LocalFrame(float("nan"), 0.0)
