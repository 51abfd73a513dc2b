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


# ---------------------------------------------------------------- the Foxglove scene


@pytest.fixture(scope="module")
def foxglove_result(
    seq_log: Path, checkpoint: Path, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    out = tmp_path_factory.mktemp("fox") / "seq.rho.mcap"
    cfg = LocalizeConfig(particles_topic=50, likelihood_topic=True)
    localize(seq_log, "helsinki", out, cfg, checkpoint)
    return out


def _foxglove_messages(path: Path) -> tuple[dict[str, list], list[str]]:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    msgs: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        schemas = [s.name for s in reader.get_summary().schemas.values()]
        for _, ch, m, dec in reader.iter_decoded_messages(log_time_order=True):
            msgs[ch.topic].append((m.log_time, dec))
    return msgs, schemas


def _grid_cells(g) -> np.ndarray:
    """A foxglove.Grid's cells as [rows, columns, fields] (uint8 or float32)."""
    types = {1: np.uint8, 7: np.float32}
    dt = types[g.fields[0].type]
    assert all(types[f.type] == dt for f in g.fields)
    rows = len(g.data) // g.row_stride
    a = np.frombuffer(g.data, dt).reshape(rows, g.column_count, len(g.fields))
    assert [f.offset for f in g.fields] == [i * np.dtype(dt).itemsize for i in range(len(g.fields))]
    return a


def test_foxglove_scene_tf_tree_grids_and_covariances(foxglove_result: Path) -> None:
    from rho_track.osm import load_map
    from rho_track.osm.render import colourize

    msgs, schemas = _foxglove_messages(foxglove_result)
    assert len(schemas) == len(set(schemas))  # one schema record per message type
    n = len(msgs["/camera/image"])
    assert n == 16 and len(msgs["/rho/pose/filtered"]) == n
    # every frame_id a message uses is reachable from map through /tf
    edges = {tr.child_frame_id: tr.parent_frame_id for _, m in msgs["/tf"] for tr in m.transforms}
    used = {m.frame_id for topic, ms in msgs.items() for _, m in ms if hasattr(m, "frame_id")}
    assert {"map", "camera", "gps"} <= used
    for fid in used | {"base_link", "odom"}:
        chain = [fid]
        while chain[-1] != "map":
            assert chain[-1] in edges, f"{fid}: no transform to map ({chain})"
            chain.append(edges[chain[-1]])
    # map -> odom -> base_link composes to the filtered pose at every frame
    tf_at: dict[int, dict] = defaultdict(dict)
    for t, m in msgs["/tf"]:
        for tr in m.transforms:
            tf_at[t][tr.child_frame_id] = tr
    for t, m in msgs["/rho/pose/filtered"]:
        p = m.pose
        want = np.array([p.position.x, p.position.y, quaternion_to_yaw(
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)])  # fmt: skip
        got = compose(_pose2(tf_at[t]["odom"]), between(IDENTITY, _pose2(tf_at[t]["base_link"])))
        np.testing.assert_allclose(got[:2], want[:2], atol=1e-6)
        assert yaw_error(got[2], want[2]) < 1e-6
    # every track's fix carries a known, positive position covariance
    for track in ("per_frame", "filtered", "smoothed"):
        for _, fx in msgs[f"/rho/fix/{track}"]:
            c = np.array(fx.position_covariance).reshape(3, 3)
            assert fx.position_covariance_type == 3 and c[0, 0] > 0 and c[1, 1] > 0, track
    # /rho/map: the colourized raster, each cell at the world position of its raster pixel
    ((t_map, g),) = msgs["/rho/map"]
    assert t_map == msgs["/camera/image"][0][0] and g.frame_id == "map"
    assert [f.name for f in g.fields] == ["red", "green", "blue", "alpha"]
    cells = _grid_cells(g)
    osm = load_map("helsinki")
    rng = np.random.default_rng(0)
    rows, cols = cells.shape[:2]
    for i, j in zip(rng.integers(0, rows, 200), rng.integers(0, cols, 200), strict=True):
        x = g.pose.position.x + (j + 0.5) * g.cell_size.x  # Grid rows run along +y
        y = g.pose.position.y + (i + 0.5) * g.cell_size.y
        u, v = np.round(osm.grid.world_to_pixel((x, y))).astype(int)
        want = colourize(osm.canvas[:, v : v + 1, u : u + 1], node_radius=0)[0, 0]
        np.testing.assert_array_equal(cells[i, j, :3], want)
    # the map grid covers the whole trajectory
    xy = np.array([[m.pose.position.x, m.pose.position.y] for _, m in msgs["/rho/pose/smoothed"]])
    assert (xy[:, 0] > g.pose.position.x).all() and (xy[:, 1] > g.pose.position.y).all()
    assert (xy[:, 0] < g.pose.position.x + cols * g.cell_size.x).all()
    assert (xy[:, 1] < g.pose.position.y + rows * g.cell_size.y).all()
    # /rho/likelihood: one float grid per frame, max 1, its peak near the filter's estimate
    assert len(msgs["/rho/likelihood"]) == n
    filt = {t: np.array([m.pose.position.x, m.pose.position.y])
            for t, m in msgs["/rho/pose/filtered"]}  # fmt: skip
    dist = []
    for t, lk in msgs["/rho/likelihood"]:
        a = _grid_cells(lk)[:, :, 0]
        assert lk.frame_id == "map" and a.max() == pytest.approx(1.0)
        i, j = np.unravel_index(np.argmax(a), a.shape)
        peak = np.array([lk.pose.position.x + (j + 0.5) * lk.cell_size.x,
                         lk.pose.position.y + (i + 0.5) * lk.cell_size.y])  # fmt: skip
        dist.append(np.hypot(*(peak - filt[t])))
    assert np.median(dist) < 3.0, dist
