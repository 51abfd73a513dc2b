"""``localize --output-format ros2``: a ROS 2 MCAP that rosbags reads with its own
message definitions, whose transform tree places base_link at the filter's estimate, and
that ``report`` reads into the same numbers as the Foxglove result."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from rho_track.geo import between, compose, yaw_error
from rho_track.pipeline.localize import LocalizeConfig, LocalizeResult, localize
from rho_track.pipeline.outputs import IDENTITY
from rho_track.pipeline.report import build_report, read_result
from sequences import open_log
from sequences.log.schema import quaternion_to_yaw


@pytest.fixture(scope="module")
def ros2_result(seq_log: Path, checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ros2") / "seq.rho.mcap"
    cfg = LocalizeConfig(output_format="ros2", particles_topic=50, likelihood_topic=True)
    localize(seq_log, "helsinki", out, cfg, checkpoint)
    return out


def _pose2(tr) -> np.ndarray:
    q = tr.rotation
    return np.array([tr.translation.x, tr.translation.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])


def test_rosbags_reads_it_and_the_tf_tree_is_consistent(ros2_result: Path) -> None:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs: dict[str, list] = defaultdict(list)
    with RosbagsReader(ros2_result) as bag:
        for conn, t, raw in bag.messages():
            msgs[conn.topic].append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    n = len(msgs["/camera/image/compressed"])
    assert n == 16 and len(msgs["/rho/pose/filtered"]) == n and len(msgs["/gps/fix"]) == n
    # every frame_id of a message is reachable from map through /tf and /tf_static
    edges = {}
    for topic in ("/tf", "/tf_static"):
        for _, m in msgs[topic]:
            for tr in m.transforms:
                edges[tr.child_frame_id] = tr.header.frame_id
    used = {m.header.frame_id for topic, ms in msgs.items() if topic not in ("/tf", "/tf_static")
            for _, m in ms if hasattr(m, "header")}  # fmt: skip
    for fid in used | {"camera", "base_link"}:
        chain = [fid]
        while chain[-1] != "map":
            assert chain[-1] in edges, f"{fid}: no transform to map ({chain})"
            chain.append(edges[chain[-1]])
    # map -> odom -> base_link composes to the filtered pose at every frame
    odom_of = {t: m for t, m in msgs["/odom"]}
    tf_at = {t: {tr.child_frame_id: tr.transform for tr in m.transforms} for t, m in msgs["/tf"]}
    for t, m in msgs["/rho/pose/filtered"]:
        p = m.pose.pose
        want = np.array([p.position.x, p.position.y,
                         quaternion_to_yaw(p.orientation.x, p.orientation.y, p.orientation.z,
                                           p.orientation.w)])  # fmt: skip
        # a child frame's pose in its parent -> a body increment: between(identity, .)
        step = between(IDENTITY, _pose2(tf_at[t]["base_link"]))
        got = compose(_pose2(tf_at[t]["odom"]), step)
        np.testing.assert_allclose(got[:2], want[:2], atol=1e-6)
        assert yaw_error(got[2], want[2]) < 1e-6
        # odom -> base_link is the log's odometry
        o = odom_of[t].pose.pose.position
        assert (tf_at[t]["base_link"].translation.x, tf_at[t]["base_link"].translation.y) == (
            pytest.approx(o.x),
            pytest.approx(o.y),
        )
        c = np.array(m.pose.covariance).reshape(6, 6)
        assert c[0, 0] > 0 and c[1, 1] > 0 and c[5, 5] > 0  # the filter's, in m and rad
    grid = msgs["/rho/likelihood"][0][1]
    assert len(grid.data) == grid.info.width * grid.info.height and max(grid.data) == 100
    assert len(msgs["/rho/particles"][0][1].poses) == 50


def test_report_reads_the_ros2_result_into_the_same_numbers(
    ros2_result: Path, localized: LocalizeResult
) -> None:
    assert open_log(ros2_result, decode_images=False).family == "ros2"
    a, b = read_result(localized.path), read_result(ros2_result)
    for k in ("per_frame", "filtered", "smoothed", "gps"):
        np.testing.assert_allclose(b.tracks[k], a.tracks[k], atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(b.truth, a.truth, atol=1e-9)
    ra, rb = build_report([a]), build_report([b])
    for k in ("per_frame", "filtered", "smoothed", "gps"):
        assert ra[k] == rb[k]
    assert ra["counts"] == rb["counts"]
