"""Mapillary import from a fixture folder built here from the documented API v4 fields."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rho_track.cli import main
from rho_track.errors import ConfigError, LogError
from rho_track.geo import LocalFrame, between, yaw_error
from sequences import ODOM_PRESETS, import_mapillary, open_log
from sequences.importers.mapillary import yaw_from_rotation

LAT0, LON0 = 46.4983, 11.3548  # Bolzano


def _rvec(heading_deg: float) -> list[float]:
    """OpenSfM world(ENU) -> camera rotation of a level camera with this compass heading."""
    h = np.radians(heading_deg)
    R = np.array([[np.cos(h), -np.sin(h), 0.0], [0.0, 0.0, -1.0], [np.sin(h), np.cos(h), 0.0]])
    return cv2.Rodrigues(R)[0].ravel().tolist()


def _jpeg(path: Path, w: int, h: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), rng.integers(0, 255, 3), np.uint8)
    cv2.imwrite(str(path), img)


def _record(i: int, seq: str, camera: str, t_ms: int, w: int, h: int) -> dict:
    lat, lon = LAT0 + 1e-4 * i, LON0 + 2e-4 * i
    return {
        "id": f"{seq}{i:03d}",
        "sequence": seq,
        "captured_at": t_ms,
        "geometry": {"type": "Point", "coordinates": [lon + 2e-5, lat - 1e-5]},
        "computed_geometry": {"type": "Point", "coordinates": [lon, lat]},
        "compass_angle": 10.0 * i + 3.0,
        "computed_compass_angle": (350.0 + 10.0 * i) % 360,
        "computed_rotation": _rvec((350.0 + 10.0 * i) % 360),
        "altitude": 260.0 + i,
        "computed_altitude": 258.0 + i,
        "camera_type": camera,
        "camera_parameters": [0.8, -0.1, 0.01] if camera == "perspective" else [],
        "width": w,
        "height": h,
    }


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    d = tmp_path / "mly"
    d.mkdir()
    # Sequence "persp": one <id>.json per image, written out of time order.
    persp = [
        _record(i, "persp", "perspective", 1_650_000_000_000 + 2000 * i, 64, 48) for i in range(6)
    ]
    del persp[2]["computed_geometry"]  # SfM failed for this image
    for i in [3, 0, 5, 1, 4, 2]:
        r = persp[i]
        (d / f"{r['id']}.json").write_text(json.dumps(r))
        if i != 4:  # image 4's file is missing
            _jpeg(d / f"{r['id']}.jpg", 64, 48, i)
    _jpeg(d / "orphan.jpg", 64, 48, 99)  # an image without metadata
    # Sequence "pano": the API's {"data": [...]} envelope in one file.
    pano = [
        _record(i, "pano", "spherical", 1_660_000_000_000 + 1500 * i, 128, 64) for i in range(3)
    ]
    del pano[1]["computed_compass_angle"]  # heading from computed_rotation instead
    pano.append({**_record(3, "pano", "fisheye", 1_660_000_009_000, 128, 64)})
    pano.append(
        {
            **_record(4, "pano", "spherical", 1_660_000_012_000, 128, 64),
            "geometry": {"type": "Point", "coordinates": [float("nan"), 1.0]},
        }
    )
    for r in pano:
        _jpeg(d / f"{r['id']}.jpg", 128, 64, 7)
    (d / "images.json").write_text(json.dumps({"data": pano[::-1]}))
    return d


def test_import_both_layouts(folder: Path, tmp_path: Path) -> None:
    report = import_mapillary(folder, tmp_path / "out.mcap", simulate_odometry=True)
    outs = {seq: (p, n) for p, seq, n in report.outputs}
    assert {s: n for s, (_, n) in outs.items()} == {"persp": 5, "pano": 3}
    assert outs["persp"][0] == tmp_path / "out_persp.mcap"
    assert report.skipped == {
        "image file missing": 1,
        "image file without metadata": 1,
        "fisheye camera without valid camera_parameters": 1,
        "metadata without valid raw geometry (NaN or missing coordinates)": 1,
    }
    assert report.notes == {"without computed pose (no ground truth, no odometry)": 1}

    r = open_log(outs["persp"][0])
    assert r.meta.source == "mapillary" and r.meta.camera_model == "pinhole"
    assert r.meta.extra["odometry_source"] == "simulated_from_ground_truth"
    assert (r.meta.origin_lat, r.meta.origin_lon) == (LAT0 - 1e-5, LON0 + 2e-5)
    frames = list(r)
    ids = [0, 1, 2, 3, 5]
    assert [f.timestamp_ns for f in frames] == [(1_650_000_000_000 + 2000 * i) * 10**6 for i in ids]
    enu = LocalFrame(r.meta.origin_lat, r.meta.origin_lon)
    for f, i in zip(frames, ids, strict=True):
        assert f.camera.width == 64 and f.camera.K[0, 0] == pytest.approx(0.8 * 64)
        assert f.camera.D == (-0.1, 0.01, 0.0, 0.0)
        assert (f.gps.lat, f.gps.lon, f.gps.alt) == (
            LAT0 + 1e-4 * i - 1e-5,
            LON0 + 2e-4 * i + 2e-5,
            260.0 + i,
        )
        assert f.extra["image_bytes"] == (folder / f"persp{i:03d}.jpg").read_bytes()
        if i == 2:
            assert f.ground_truth is None and f.odom is None
            continue
        xy = enu.to_enu_xy(LAT0 + 1e-4 * i, LON0 + 2e-4 * i)
        np.testing.assert_allclose(
            f.ground_truth, [xy[0], xy[1], (350.0 + 10 * i) % 360], atol=1e-6
        )
    # Noise-free odometry: the same relative motions as ground truth, across the gap too.
    with_pose = [f for f in frames if f.odom is not None]
    np.testing.assert_allclose(with_pose[0].odom, [0.0, 0.0, 0.0], atol=1e-9)
    for a, b in itertools.pairwise(with_pose):
        np.testing.assert_allclose(
            between(a.odom, b.odom), between(a.ground_truth, b.ground_truth), atol=1e-6
        )

    p = open_log(outs["pano"][0])
    assert p.meta.camera_model == "equirectangular"
    pf = list(p)
    assert all(f.camera.model == "equirectangular" and f.camera.K is None for f in pf)
    assert yaw_error(pf[1].ground_truth[2], 0.0) < 1e-6  # from computed_rotation (350 + 10)


def test_odometry_noise_is_seeded_and_documented(folder: Path, tmp_path: Path) -> None:
    noise = ODOM_PRESETS["high"]  # the one simulated-odometry model (sequences.noise)
    kw = {"odom_noise": noise, "odom_seed": 3, "simulate_odometry": True}
    a = import_mapillary(folder, tmp_path / "a.mcap", **kw).outputs[0][0]
    b = import_mapillary(folder, tmp_path / "b.mcap", **kw).outputs[0][0]
    fa, fb = list(open_log(a)), list(open_log(b))
    assert json.loads(open_log(a).meta.extra["odom_noise"]) == {
        "scale_error": [0.0, 0.0],
        "heading_sigma_deg": [1.0, 1.0],
        "translation_sigma": 0.05,
        "translation_sigma_m": 0.1,
        "heading_sigma_per_deg": 0.05,
        "seed": 3,
    }
    odo_a = np.array([f.odom for f in fa if f.odom is not None])
    odo_b = np.array([f.odom for f in fb if f.odom is not None])
    np.testing.assert_array_equal(odo_a, odo_b)
    gt = [f.ground_truth for f in fa if f.ground_truth is not None]
    d_odo = between(odo_a[:-1], odo_a[1:])
    d_gt = between(np.array(gt[:-1]), np.array(gt[1:]))
    assert np.abs(d_odo - d_gt).max() > 1e-3  # noise was applied ...
    assert np.abs(d_odo[:, :2] - d_gt[:, :2]).max() < 5.0  # ... at a plausible scale


def test_imports_have_no_odometry_unless_asked(folder: Path, tmp_path: Path) -> None:
    """Mapillary gives images and GPS: by default the log has no /odom (odometry simulated
    from the computed poses would be derived from the ground truth itself)."""
    report = import_mapillary(folder, tmp_path / "out.mcap")
    assert report.notes["without computed pose (no ground truth)"] == 1
    for path, _, _ in report.outputs:
        r = open_log(path)
        assert not r.has_role("odom") and "odometry_source" not in r.meta.extra
        frames = list(r)
        assert all(f.odom is None for f in frames)
        assert sum(f.ground_truth is not None for f in frames) >= 2
    with pytest.raises(ConfigError, match="--simulate-odometry"):
        import_mapillary(folder, tmp_path / "x.mcap", odom_noise=ODOM_PRESETS["low"])


def test_fisheye_images_are_undistorted_to_pinhole(tmp_path: Path) -> None:
    """Bright dots drawn where OpenCV's fisheye model projects known 3D points land, after
    the import, where the pinhole model with the log's K projects them."""
    d = tmp_path / "fish"
    d.mkdir()
    w, h, focal, k1, k2 = 256, 192, 0.45, 0.05, -0.01
    f = focal * max(w, h)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    D = np.array([k1, k2, 0.0, 0.0])
    pts = np.array([[x, y, 1.0] for x in (-0.5, 0.0, 0.45) for y in (-0.3, 0.0, 0.35)])
    uv = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)[0]
    img = np.zeros((h * 4, w * 4, 3), np.uint8)  # drawn at 4x, then downsampled: sub-pixel
    for u, v in uv.reshape(-1, 2):
        cv2.circle(img, (round(u * 4 + 1.5), round(v * 4 + 1.5)), 6, (255, 255, 255), -1)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(d / "fe000.png"), img)
    rec = {**_record(0, "fe", "fisheye", 1_670_000_000_000, w, h),
           "camera_parameters": [focal, k1, k2]}  # fmt: skip
    (d / "fe000.json").write_text(json.dumps(rec))
    report = import_mapillary(d, tmp_path / "fe.mcap")
    assert report.notes["fisheye, undistorted to pinhole"] == 1
    r = open_log(tmp_path / "fe.mcap")
    assert r.meta.camera_model == "pinhole" and "fisheye" in r.meta.extra
    (frame,) = list(r)
    assert frame.camera.D == () and frame.camera.K is not None
    Kn = frame.camera.K
    want = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), Kn, np.zeros(4))[0].reshape(-1, 2)
    grey = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
    n, _, _, cents = cv2.connectedComponentsWithStats((grey > 100).astype(np.uint8))
    got = cents[1:]
    assert n - 1 == len(pts)
    dist = np.linalg.norm(got[:, None] - want[None], axis=2).min(axis=0)
    assert dist.max() < 1.0, dist  # px
    # the undistortion is not the identity: the dots moved
    moved = np.linalg.norm(uv.reshape(-1, 2) - want, axis=1).max()
    assert moved > 5.0


def test_yaw_from_rotation() -> None:
    for h in [0.0, 30.0, 135.0, 270.0, 359.0]:
        assert yaw_error(yaw_from_rotation(_rvec(h)), h) < 1e-9


def test_cli_import_and_log_info(folder: Path, tmp_path: Path, capsys) -> None:
    assert main(["import-mapillary", str(folder), "--out", str(tmp_path / "o.mcap")]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and "skipped 1 image(s): image file missing" in out
    assert main(["log-info", str(tmp_path / "o_pano.mcap"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 3 and info["camera_model"] == "equirectangular"
    assert info["has_ground_truth"] and info["family"] == "foxglove"
    lat_lo, lon_lo, lat_hi, lon_hi = info["bbox_latlon"]
    assert lat_lo == pytest.approx(LAT0 - 1e-5) and lat_hi == pytest.approx(LAT0 + 2e-4 - 1e-5)
    assert lon_lo == pytest.approx(LON0 + 2e-5) and lon_hi == pytest.approx(LON0 + 4e-4 + 2e-5)
    assert info["image_size"] == [128, 64]


def test_unusable_folder(tmp_path: Path, capsys) -> None:
    with pytest.raises(LogError, match="no Mapillary image metadata"):
        import_mapillary(tmp_path, tmp_path / "x.mcap")
    (tmp_path / "a.json").write_text(json.dumps({"id": "a", "sequence": "s"}))
    assert main(["import-mapillary", str(tmp_path), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "no usable images" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
