"""The renderer on hand-made worlds with known answers (geometry, convention, depth)."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.camera import angles_to_equirect_pixel, equirect_pixel_to_angles
from sequences.synth.render import SKY, Appearance, pixel_directions, render_panorama
from sequences.synth.world import M_BUILDING, M_CROWN, M_POST, M_TRUNK, empty_world

W, H = 720, 360  # 0.5 deg per pixel
CAM_H = 2.0
# one building: x 20..30 m (east), y -5..5 m, 12 m tall; the camera at the origin
X_NEAR, X_FAR, HALF_Y, B_H = 20.0, 30.0, 5.0, 12.0


def one_building_world():
    w = empty_world((-60.0, -60.0), (60.0, 60.0))
    ring = np.array([(X_NEAR, -HALF_Y), (X_FAR, -HALF_Y), (X_FAR, HALF_Y), (X_NEAR, HALF_Y)])
    w.fill_polygon([ring], M_BUILDING, B_H, style=1)
    return w


@pytest.fixture(scope="module")
def world():
    return one_building_world()


def _building_columns(label: np.ndarray) -> np.ndarray:
    return np.nonzero((label == M_BUILDING).any(axis=0))[0]


def test_convention_matches_rho_track_camera() -> None:
    yaw, elev = pixel_directions(W, H)
    az, el = equirect_pixel_to_angles(np.arange(W), np.arange(H), W, H)
    np.testing.assert_allclose(yaw, az)
    np.testing.assert_allclose(elev, el)


@pytest.mark.parametrize("heading", [90.0, 0.0, 200.0])
def test_building_at_expected_columns(world, heading: float) -> None:
    """The building's near face spans azimuth 90 +- atan(5 / 20) deg (compass), so it
    appears at exactly those columns, relative to the heading, clockwise to the right."""
    p = render_panorama(world, (0.0, 0.0, heading), CAM_H, width=W, height=H)
    half = np.degrees(np.arctan2(HALF_Y, X_NEAR))
    rel = 90.0 - heading
    c_lo, _ = angles_to_equirect_pixel(rel - half, 0.0, W, H)
    c_hi, _ = angles_to_equirect_pixel(rel + half, 0.0, W, H)
    cols = _building_columns(p.label)
    az, _ = equirect_pixel_to_angles(cols, 0, W, H)
    d = (az - rel + 180.0) % 360.0 - 180.0  # offset from the building's centre direction
    assert np.all(np.abs(d) <= half + 0.5), "building outside its angular extent"
    expect = np.round(np.arange(np.ceil(c_lo), np.floor(c_hi) + 1)) % W
    assert set(expect.astype(int)) <= set(cols.tolist()), "columns inside the extent missing"


def test_building_top_rows_and_depth(world) -> None:
    """Along the heading the face's top is at elevation atan((12 - 2) / (20 / cos az));
    depth equals the exact range to the face within a pixel's size."""
    p = render_panorama(world, (0.0, 0.0, 90.0), CAM_H, width=W, height=H)
    yaw, elev = pixel_directions(W, H)
    half = np.degrees(np.arctan2(HALF_Y, X_NEAR))
    pix = np.radians(180.0 / H)
    checked = 0
    for c in np.nonzero(np.abs(yaw) < half - 1.0)[0]:
        dh = X_NEAR / np.cos(np.radians(yaw[c]))  # horizontal distance to the near face
        top_el = np.degrees(np.arctan2(B_H - CAM_H, dh))
        rows = np.nonzero(p.label[:, c] == M_BUILDING)[0]
        _, r_top = angles_to_equirect_pixel(0.0, top_el, W, H)
        assert abs(rows.min() - r_top) <= 1.0
        _, r_foot = angles_to_equirect_pixel(0.0, np.degrees(np.arctan2(-CAM_H, dh)), W, H)
        assert abs(rows.max() - r_foot) <= 1.0
        true = dh / np.cos(np.radians(elev[rows]))
        np.testing.assert_array_less(np.abs(p.depth[rows, c] - true), true * pix)
        checked += 1
    assert checked > 20
    # above the building: sky, infinitely far
    c0 = W // 2
    assert p.label[0, c0] == SKY and np.isinf(p.depth[0, c0])


def test_ground_depth_is_the_ground_plane_range(world) -> None:
    p = render_panorama(world, (0.0, 0.0, 270.0), CAM_H, width=W, height=H)  # facing away
    _, elev = pixel_directions(W, H)
    rows = np.nonzero((elev < -3.0) & (elev > -80.0))[0]
    c = W // 2
    true = CAM_H / np.sin(np.radians(-elev[rows]))
    np.testing.assert_allclose(p.depth[rows, c], true, rtol=1e-3)


def test_thin_post_and_floating_crown() -> None:
    """A one-cell post 25 m away on a diagonal ray is not skipped (exact traversal);
    under a tree crown (base 3 m) the ray sees the building behind it, and leaves above."""
    w = one_building_world()
    c_post = 3 * W // 8  # azimuth -44.75 deg
    az = np.radians(equirect_pixel_to_angles(c_post, 0, W, H)[0])
    w.add_post((25.0 * np.sin(az), 25.0 * np.cos(az)), 6.0)
    w.add_tree((10.0, 0.0), 2.0, 3.0, 8.0, (60, 100, 50), trunk_radius_m=0.1)  # east
    north = render_panorama(w, (0.0, 0.0, 0.0), CAM_H, width=W, height=H)
    cols = np.nonzero((north.label == M_POST).any(axis=0))[0]
    assert c_post in cols and np.all(np.abs(cols - c_post) <= 1)
    east = render_panorama(w, (0.0, 0.0, 90.0), CAM_H, width=W, height=H)
    _, elev = pixel_directions(W, H)
    c = W // 2 + 6  # 3 deg right of the heading: misses the trunk, passes under the crown
    col = east.label[:, c]
    under = (elev > np.degrees(np.arctan2(0.5 - CAM_H, 20.0))) & (elev < 0.0)
    assert np.all(col[under] == M_BUILDING)
    assert (col == M_CROWN).sum() > 5
    assert (east.label == M_TRUNK).any()


def test_render_is_deterministic_and_noise_is_seeded(world) -> None:
    a = Appearance(noise_sigma=2.0)
    p1 = render_panorama(world, (1.0, 2.0, 33.0), 2.3, a, np.random.default_rng(4), 128, 64)
    p2 = render_panorama(world, (1.0, 2.0, 33.0), 2.3, a, np.random.default_rng(4), 128, 64)
    p3 = render_panorama(world, (1.0, 2.0, 33.0), 2.3, a, np.random.default_rng(5), 128, 64)
    assert p1.image.tobytes() == p2.image.tobytes()
    assert p1.image.tobytes() != p3.image.tobytes()
    np.testing.assert_array_equal(p1.depth, p3.depth)


@pytest.mark.parametrize(
    "camera",
    [
        {},
        {"pitch_deg": 4.0, "roll_deg": -3.0},
        {"hfov_deg": 70.0, "D": (-0.12, 0.02, 0.001, -0.001, 0.0)},
    ],
    ids=["level", "tilted", "distorted"],
)
def test_pinhole_view_puts_the_buildings_corners_where_K_and_D_say(world, camera) -> None:
    """A pinhole camera at the origin facing east (yaw 90): each corner of the building's
    near face projects (``cv2.projectPoints`` with K, D, and the camera's tilt) to a pixel
    whose neighbour 1.5 px toward the face is building and 1.5 px away from it is not;
    every face pixel's depth is the range to the face's plane along its own ray. The face
    is where the world's cells put it: the cells centred on x = 20 m and y = +-5 m reach
    half a cell further."""
    import cv2

    from rho_track.camera import tilt_rays
    from sequences.synth.render import PinholeCamera, render_pinhole

    cam = PinholeCamera(**camera)
    view = render_pinhole(world, (0.0, 0.0, 90.0), CAM_H, cam)
    R = tilt_rays(np.eye(3), cam.pitch_deg, cam.roll_deg).T  # columns: camera axes, level

    def project(east: float, north: float, up: float) -> np.ndarray:
        level = np.array([-north, -(up - CAM_H), east])  # x right (south), y down, z forward
        p, _ = cv2.projectPoints((R.T @ level)[None], np.zeros(3), np.zeros(3), cam.K,
                                 np.asarray(cam.D or (0.0,) * 5, np.float64))  # fmt: skip
        return p.reshape(2)

    half_cell = world.grid.resolution / 2
    near, side = X_NEAR - half_cell, HALF_Y + half_cell
    centre = project(near, 0.0, B_H / 2)
    for north, up in ((side, B_H), (-side, B_H), (side, 0.0), (-side, 0.0)):
        c = project(near, north, up)
        unit = (centre - c) / np.linalg.norm(centre - c)
        u_in, v_in = np.round(c + 1.5 * unit).astype(int)
        u_out, v_out = np.round(c - 1.5 * unit).astype(int)
        assert view.label[v_in, u_in] == M_BUILDING, (north, up, c)
        assert view.label[v_out, u_out] != M_BUILDING, (north, up, c)
    rays = cam.rays()  # level frame: x right = south, y down, z forward = east
    face = view.label == M_BUILDING
    true = near * np.linalg.norm(rays, axis=-1) / rays[..., 2]
    pix = np.radians(cam.hfov_deg / cam.width)
    assert face.sum() > 1000
    # nearest strip pixel: off by up to a pixel's angle, on a face seen obliquely
    np.testing.assert_array_less(np.abs(view.depth - true)[face], 3 * true[face] * pix + 0.05)
