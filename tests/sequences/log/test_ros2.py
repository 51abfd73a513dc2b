"""ROS 2 (cdr) logs written with mcap-ros2-support read into the same Frames."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from sequences import open_log, write_log
from sequences.log.writer import encode_image
from tests.sequences.log.fixtures import make_frames, make_meta, write_ros2_log


def _pair(tmp_path: Path, n: int = 5, **kw):
    frames = make_frames(n, seed=7)
    jpegs = [encode_image(f.image) for f in frames]
    ros = write_ros2_log(tmp_path / "ros.mcap", frames, kw.pop("meta", make_meta()), jpegs, **kw)
    fox = tmp_path / "fox.mcap"
    write_log(fox, make_meta(), frames)
    return frames, jpegs, ros, fox


def test_ros2_log_reads_into_the_same_frames(tmp_path: Path) -> None:
    frames, jpegs, ros, fox = _pair(tmp_path)
    r = open_log(ros)
    assert r.family == "ros2" and r.header_profile == "ros2"
    assert r.meta == make_meta() and len(r) == len(frames)
    got, ref = list(r), list(open_log(fox))
    for g, f, j in zip(got, ref, jpegs, strict=True):
        assert g.timestamp_ns == f.timestamp_ns
        np.testing.assert_allclose(g.odom, f.odom, atol=1e-9)
        np.testing.assert_allclose(g.ground_truth, f.ground_truth, atol=1e-9)
        assert (g.gps.lat, g.gps.lon, g.gps.alt) == (f.gps.lat, f.gps.lon, f.gps.alt)
        np.testing.assert_array_equal(g.gps.covariance_enu, f.gps.covariance_enu)
        np.testing.assert_array_equal(g.camera.K, f.camera.K)
        assert g.camera.D == f.camera.D
        assert g.extra["image_bytes"] == j  # the same JPEG bytes, so the same pixels
        np.testing.assert_array_equal(g.image, f.image)


def test_rosbags_reads_the_ros2_log_with_its_own_definitions(tmp_path: Path) -> None:
    """rosbags deserializes with its bundled Humble types: our message definitions match
    the standard wire format."""
    frames, jpegs, ros, _ = _pair(tmp_path, n=3)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    seen: dict[str, list] = {}
    with RosbagsReader(ros) as bag:
        for conn, t, raw in bag.messages():
            seen.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    assert [bytes(m.data) for _, m in seen["/camera/image/compressed"]] == jpegs
    assert [m.latitude for _, m in seen["/gps/fix"]] == [f.gps.lat for f in frames]
    t, odom = seen["/odom"][1]
    assert t == frames[1].timestamp_ns == odom.header.stamp.sec * 10**9 + odom.header.stamp.nanosec
    assert odom.pose.pose.position.x == frames[1].odom[0]
    assert list(seen["/camera/camera_info"][0][1].k) == frames[0].camera.K.reshape(9).tolist()


def test_ros2_without_metadata_and_with_a_no_fix(tmp_path: Path, caplog) -> None:
    frames = make_frames(4, seed=8)
    jpegs = [encode_image(f.image) for f in frames]
    ros = write_ros2_log(tmp_path / "bare.mcap", frames, None, jpegs, no_fix_at=0)
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        r = open_log(ros)
        got = list(r)
    assert "no rho_track.sequence metadata" in caplog.text
    # Origin at the first valid fix (frame 0 reports STATUS_NO_FIX).
    assert (r.meta.origin_lat, r.meta.origin_lon) == (frames[1].gps.lat, frames[1].gps.lon)
    assert r.meta.camera_model == "pinhole"  # a camera_info topic is present
    np.testing.assert_allclose(got[1].gps.xy, (0.0, 0.0), atol=1e-6)
    # The no-fix message is skipped; frame 0 takes the nearest fix within max_gap (frame 1's).
    assert got[0].gps.timestamp_ns == frames[1].gps.timestamp_ns
    assert "skipped 1 gps: NaN values" in caplog.text
    strict = list(open_log(ros, max_gap_s=0.05))
    assert strict[0].gps is None and strict[1].gps is not None


def test_topic_names_are_configurable(tmp_path: Path, caplog) -> None:
    frames, _, ros, _ = _pair(tmp_path, n=3)
    r = open_log(ros, topics={"odom": "/ground_truth/odom"})
    np.testing.assert_allclose([f.odom for f in r], [f.ground_truth for f in frames], atol=1e-9)
    # Ground truth must be in the log's ENU "map" frame: an odometry topic is refused.
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        r = open_log(ros, topics={"ground_truth": "/odom"})
    assert [f.ground_truth for f in r] == [None] * 3
    assert "frame 'odom', not the log's ENU frame 'map'" in (r.ground_truth_refused or "")
    assert "ground truth left out" in caplog.text
