"""Logs as real recordings are: rosbag2 folders written by rosbags, raw images, topics
with other names, odometry in /tf, fixes whose covariance type matters, no rho_track
metadata, ground truth in a frame whose origin is elsewhere."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from rho_track.cli import main
from rho_track.errors import LogError
from rho_track.geo import LocalFrame
from sequences import open_log
from sequences.log.images import decode_raw
from sequences.log.info import log_info
from sequences.log.schema import RawLayout, fix_covariance
from tests.sequences.log.fixtures import ORIGIN, make_frames, write_rosbag2

TOPICS = {
    "image": "/camera/color/image_raw",
    "calibration": "/camera/color/camera_info",
    "gps": "/ublox/fix",
    "ground_truth": "/vicon/pose",
}


def _bag(tmp_path: Path, name: str = "bag", n: int = 6, **kw) -> tuple[list, Path]:
    frames = make_frames(n, seed=11)
    return frames, write_rosbag2(tmp_path / name, frames, topics=TOPICS, **kw)


def test_rosbag2_folder_with_raw_images_and_other_topic_names(tmp_path: Path) -> None:
    """Two files listed in metadata.yaml, raw rgb8 images, camera info and NavSatFix found
    by schema, odometry from /tf, ground truth named with a topic remapping."""
    frames, bag = _bag(tmp_path, split_at=3)
    r = open_log(bag, topics={"ground_truth": TOPICS["ground_truth"]}, origin=ORIGIN)
    assert r.family == "ros2" and len(r.files) == 2 and len(r) == len(frames)
    assert r.topics.image == TOPICS["image"] and r.topics.gps == TOPICS["gps"]
    assert r.topics.calibration == TOPICS["calibration"] and r.topics.odom == "/tf"
    assert r.origin_source == "given" and r.ground_truth_refused is None
    got = list(r)
    assert [g.timestamp_ns for g in got] == [f.timestamp_ns for f in frames]
    for g, f in zip(got, frames, strict=True):
        np.testing.assert_array_equal(g.image, f.image)  # raw: the very pixels
        np.testing.assert_allclose(g.odom, f.odom, atol=1e-9)  # odom -> base_link, not map
        np.testing.assert_allclose(g.ground_truth, f.ground_truth, atol=1e-9)
        np.testing.assert_allclose(g.gps.xy, f.gps.xy, atol=1e-6)
        np.testing.assert_array_equal(g.camera.K, f.camera.K)
        # DIAGONAL_KNOWN: the off-diagonal terms in the message are not used
        np.testing.assert_array_equal(g.gps.covariance_enu, np.diag(np.diag(f.gps.covariance_enu)))
        assert g.extra == {}  # raw images have no compressed bytes to copy
    # one file or two: the same frames
    _, one = _bag(tmp_path, "one")
    a = list(open_log(one, topics={"ground_truth": TOPICS["ground_truth"]}, origin=ORIGIN))
    for x, y in zip(a, got, strict=True):
        np.testing.assert_array_equal(x.image, y.image)
        np.testing.assert_array_equal(x.odom, y.odom)


@pytest.mark.parametrize("encoding", ["bgr8", "mono8"])
def test_other_raw_encodings(tmp_path: Path, encoding: str) -> None:
    frames, bag = _bag(tmp_path, n=2, encoding=encoding)
    got = list(open_log(bag, origin=ORIGIN))
    for g, f in zip(got, frames, strict=True):
        want = f.image if encoding == "bgr8" else np.repeat(f.image[:, :, 1:2], 3, axis=2)
        np.testing.assert_array_equal(g.image, want)


def test_decode_raw_against_opencv_and_by_hand() -> None:
    rng = np.random.default_rng(3)
    h, w = 6, 8
    mono16 = rng.integers(0, 65535, (h, w), dtype=np.uint16)
    for big in (False, True):
        data = mono16.astype(">u2" if big else "<u2").tobytes()
        rgb = decode_raw(data, RawLayout(w, h, "mono16", 2 * w, big))
        assert rgb is not None
        np.testing.assert_array_equal(rgb[:, :, 0], (mono16 >> 8).astype(np.uint8))
    bayer = rng.integers(0, 255, (h, w), dtype=np.uint8)
    got = decode_raw(bayer.tobytes(), RawLayout(w, h, "bayer_rggb8", w))
    np.testing.assert_array_equal(got, cv2.cvtColor(bayer, cv2.COLOR_BayerRG2RGB))
    uyvy = rng.integers(0, 255, (h, w, 2), dtype=np.uint8)
    got = decode_raw(uyvy.tobytes(), RawLayout(w, h, "yuv422", 2 * w))
    np.testing.assert_array_equal(got, cv2.cvtColor(uyvy, cv2.COLOR_YUV2RGB_UYVY))
    # padded rows (step > width * channels) are cropped
    rgba = rng.integers(0, 255, (h, w, 4), dtype=np.uint8)
    padded = np.concatenate([rgba.reshape(h, -1), np.zeros((h, 5), np.uint8)], axis=1)
    got = decode_raw(padded.tobytes(), RawLayout(w, h, "rgba8", 4 * w + 5))
    np.testing.assert_array_equal(got, rgba[:, :, :3])
    assert decode_raw(bayer.tobytes(), RawLayout(w, h, "32FC1", 4 * w)) is None  # unknown
    assert decode_raw(bayer.tobytes()[:-1], RawLayout(w, h, "mono8", w)) is None  # short


def test_fix_covariance_types() -> None:
    full = np.arange(1.0, 10.0)
    assert np.isnan(fix_covariance(full, 0)).all()  # UNKNOWN
    np.testing.assert_array_equal(fix_covariance(full, 1), full.reshape(3, 3))  # APPROXIMATED
    np.testing.assert_array_equal(fix_covariance(full, 2), np.diag([1.0, 5.0, 9.0]))
    np.testing.assert_array_equal(fix_covariance(full, 3), full.reshape(3, 3))  # KNOWN
    assert np.isnan(fix_covariance(full[:4], 3)).all()


def test_unknown_fix_covariance_reads_as_nan(tmp_path: Path) -> None:
    _, bag = _bag(tmp_path, n=2, covariance_type=0)
    assert all(np.isnan(f.gps.covariance_enu).all() for f in open_log(bag, origin=ORIGIN))


def test_no_metadata_no_origin_ground_truth_near_the_first_fix(tmp_path: Path, caplog) -> None:
    """The recorder's map frame starts at the first fix (as navsat_transform's does): the
    origin falls back to that fix, with a warning, and the ground truth is kept."""
    frames = make_frames(6, seed=11)
    enu = LocalFrame(*ORIGIN)
    g0 = frames[0].gps
    shift = (-g0.xy[0], -g0.xy[1])  # ground truth in a frame centred at the first fix
    bag = write_rosbag2(tmp_path / "bag", frames, topics=TOPICS, gt_offset=shift)
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        r = open_log(bag, topics={"ground_truth": TOPICS["ground_truth"]})
    assert "no --origin; origin at the first GPS fix" in caplog.text
    assert r.origin_source == "first_gps_fix" and r.ground_truth_refused is None
    assert (r.meta.origin_lat, r.meta.origin_lon) == (g0.lat, g0.lon)
    got = list(r)
    gps_xy = np.array([f.gps.xy for f in got])
    np.testing.assert_allclose(gps_xy[0], 0.0, atol=1e-6)
    gt = np.array([f.ground_truth[:2] for f in got])
    # truth and fixes agree as in the source (a few metres of GPS noise, no offset)
    d_src = np.array([np.subtract(f.gps.xy, f.ground_truth[:2]) for f in frames])
    np.testing.assert_allclose(gps_xy - gt, d_src, atol=0.05)
    assert enu is not None


def test_ground_truth_in_a_frame_elsewhere_is_refused_not_misread(tmp_path: Path, capsys) -> None:
    """Ground truth in a 'map' frame whose origin is 662 m away: without metadata and
    without --origin it is refused (named, counted out), never compared with estimates;
    with --origin at that frame's origin it reads correctly."""
    frames = make_frames(6, seed=11)
    enu = LocalFrame(*ORIGIN)
    map_origin_xy = np.array([-500.0, 434.0])  # where the recorder's map frame is
    shift = tuple(-map_origin_xy)
    bag = write_rosbag2(tmp_path / "bag", frames, topics=TOPICS, gt_offset=shift)
    gt_topic = {"ground_truth": TOPICS["ground_truth"]}
    r = open_log(bag, topics=gt_topic)
    why = r.ground_truth_refused or ""
    m = re.search(r"ground truth is (\d+) m \(median\) from the GPS fixes", why)
    assert m and abs(int(m[1]) - 662) < 20, why  # 662 m away, plus the walk and GPS noise
    assert all(f.ground_truth is None for f in r)
    assert main(["log-info", str(bag), "--topic", f"ground_truth={TOPICS['ground_truth']}"]) == 0
    out = capsys.readouterr().out
    assert "WARNING: the first GPS fix" in out and f"REFUSED: ground truth is {m[1]} m" in out
    # the map frame's origin given: the log's ENU frame is that frame; truth is right
    lat, lon, _ = enu.from_enu(*map_origin_xy, 0.0)
    r = open_log(bag, topics=gt_topic, origin=(float(lat), float(lon)))
    assert r.ground_truth_refused is None
    got = list(r)
    for g, f in zip(got, frames, strict=True):
        np.testing.assert_allclose(g.ground_truth[:2], f.ground_truth[:2] + shift, atol=1e-9)
    d = np.array([np.subtract(g.gps.xy, g.ground_truth[:2]) for g in got])
    assert np.abs(d).max() < 10.0  # and the fixes agree with it (GPS noise only)


def test_ground_truth_in_another_frame_is_refused(tmp_path: Path) -> None:
    _, bag = _bag(tmp_path, n=3, gt_frame="utm_32n")
    info = log_info(bag, topics={"ground_truth": TOPICS["ground_truth"]}, origin=ORIGIN)
    assert not info.has_ground_truth
    assert "frame 'utm_32n', not the log's ENU frame 'map'" in (info.ground_truth_refused or "")


def test_bad_bags(tmp_path: Path) -> None:
    _, bag = _bag(tmp_path, n=2)
    text = (bag / "metadata.yaml").read_text()
    (bag / "metadata.yaml").write_text(
        text.replace("storage_identifier: mcap", "storage_identifier: sqlite3")
    )
    with pytest.raises(LogError, match="stored as 'sqlite3'; only MCAP is read"):
        open_log(bag)
    (bag / "metadata.yaml").write_text(text.replace("bag_0.mcap", "gone.mcap"))
    with pytest.raises(LogError, match="lists files that are missing"):
        open_log(bag)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(LogError, match=r"a folder without \.mcap files"):
        open_log(empty)
    with pytest.raises(LogError, match="no such file or folder"):
        open_log(tmp_path / "nope")
    with pytest.raises(LogError, match="no image topic"):
        open_log(_bag(tmp_path, "two", n=2)[1], topics={"image": "/nope"})


def test_several_candidates_are_named_not_guessed(tmp_path: Path, caplog) -> None:
    from mcap_ros2.writer import Writer

    from sequences.log.ros2 import MESSAGE_DEFINITIONS

    def log(path: Path, images: list[str], fixes: list[str]) -> Path:
        with open(path, "wb") as f:
            w = Writer(f)
            img_t, fix_t = "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/NavSatFix"
            img = w.register_msgdef(img_t, MESSAGE_DEFINITIONS[img_t])
            fix = w.register_msgdef(fix_t, MESSAGE_DEFINITIONS[fix_t])
            h = {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "x"}
            for topic in images:
                w.write_message(topic, img, {"header": h, "format": "jpeg", "data": b""}, 1, 1)
            for topic in fixes:
                m = {"header": h, "status": {"status": 0, "service": 1}, "latitude": 60.0,
                     "longitude": 25.0, "altitude": 0.0, "position_covariance": [0.0] * 9,
                     "position_covariance_type": 0}  # fmt: skip
                w.write_message(topic, fix, m, 1, 1)
            w.finish()
        return path

    two_images = log(tmp_path / "a.mcap", ["/left/compressed", "/right/compressed"], ["/fix"])
    with pytest.raises(LogError, match=r"several image topics \(/left/compressed, "
                       r"/right/compressed\); choose one with --topic image=TOPIC"):  # fmt: skip
        open_log(two_images)
    r = open_log(two_images, topics={"image": "/right/compressed"})
    assert r.topics.gps == "/fix"  # the one fix topic is found
    two_fixes = log(tmp_path / "b.mcap", ["/cam/compressed"], ["/fix1", "/fix2"])
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        r = open_log(two_fixes, origin=ORIGIN)
    assert not r.has_role("gps") and "several gps topics (/fix1, /fix2)" in caplog.text
