"""Real-data paths end to end: a rosbag2 folder with raw images and other topic names
localizes as the log it was made from; a log without metadata and without --origin warns
and is reported consistently, without ground truth."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from rho_track.cli import main
from rho_track.pipeline.localize import LocalizeResult
from rho_track.pipeline.report import read_result, report
from sequences import open_log
from tests.sequences.log.fixtures import write_rosbag2

TOPICS = {
    "image": "/camera/color/image_raw",
    "calibration": "/camera/color/camera_info",
    "gps": "/ublox/fix",
    "ground_truth": "/vicon/pose",
}


@pytest.fixture(scope="module")
def bag(seq_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The rendered log as `ros2 bag record` would have it: raw rgb8 images, NavSatFix,
    /tf, ground truth as PoseStamped, no rho_track metadata, two files."""
    frames = list(open_log(seq_log))
    out = tmp_path_factory.mktemp("bag") / "drive"
    return write_rosbag2(out, frames, topics=TOPICS, covariance_type=3, split_at=7)


def test_rosbag2_with_raw_images_localizes_as_its_source(
    bag: Path, seq_log: Path, localized: LocalizeResult, checkpoint: Path, tmp_path: Path
) -> None:
    meta = open_log(seq_log, decode_images=False).meta
    out = tmp_path / "drive.rho.mcap"
    argv = ["localize", str(bag), "--osm", "helsinki", "--out", str(out),
            "--checkpoint", str(checkpoint), "--topic", f"ground_truth={TOPICS['ground_truth']}",
            "--origin", f"{meta.origin_lat!r},{meta.origin_lon!r}"]  # fmt: skip
    assert main(argv) == 0
    a, b = read_result(localized.path), read_result(out)
    np.testing.assert_array_equal(b.timestamps_ns, a.timestamps_ns)
    np.testing.assert_allclose(b.truth, a.truth, atol=1e-9)
    # the same pixels and fixes: the same per-frame volumes and estimates
    np.testing.assert_allclose(b.tracks["per_frame"], a.tracks["per_frame"], atol=1e-6)
    for k in ("filtered", "smoothed"):
        d = np.hypot(*(b.tracks[k][:, :2] - a.tracks[k][:, :2]).T)
        assert d.max() < 0.5, (k, d.max())  # odometry through /tf quaternions: ~1e-12 apart


def test_no_metadata_no_origin_warns_and_reports_without_truth(
    bag: Path, localized: LocalizeResult, checkpoint: Path, tmp_path: Path, caplog
) -> None:
    out = tmp_path / "drive.rho.mcap"
    gt = f"ground_truth={TOPICS['ground_truth']}"
    argv = ["localize", str(bag), "--osm", "helsinki", "--out", str(out),
            "--checkpoint", str(checkpoint), "--topic", gt]  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        assert main(argv) == 0
    assert "origin at the first GPS fix" in caplog.text
    # the recorder's map frame is the bundled map's, hundreds of metres from the first fix
    assert "ground truth left out" in caplog.text
    r = read_result(out)
    assert not r.has_truth and any("first GPS fix" in n for n in r.notes)
    assert any(n.startswith("ground truth refused") for n in r.notes)
    # positions are in the first fix's frame: the first fix is at (0, 0)
    np.testing.assert_allclose(r.gps_xy[0], 0.0, atol=1e-6)
    rep = report([out, localized.path], tmp_path / "rep")
    # a mixed set: recall for the log with truth, the other described without it
    assert rep["sequences"] == [read_result(localized.path).name]
    e = rep["without_ground_truth"][r.name]
    assert e["frames"] == len(r.timestamps_ns) and e["frames_with_gps"] == e["frames"]
    for k in ("per_frame", "filtered", "smoothed"):
        assert e[k]["frames_estimated"] == e["frames"]
        off = np.hypot(*(r.tracks[k][:, :2] - r.tracks["gps"][:, :2]).T)
        assert e[k]["offset_to_gps_m"]["median"] == pytest.approx(np.median(off), abs=1e-3)
    assert e["per_frame"]["sigma_m"]["median"] > 0 and e["smoothed"]["sigma_m"]["median"] > 0
    files = {p.name for p in (tmp_path / "rep").iterdir()}
    assert f"gps_offsets_{r.name}.png" in files and f"trajectory_{r.name}.png" in files
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## Without ground truth" in md and "ground truth refused" in md
    assert json.loads((tmp_path / "rep" / "report.json").read_text()) == rep
    # a report of only logs without truth is a report too (no recall table)
    rep2 = report([out], tmp_path / "rep2")
    assert rep2["sequences"] == [] and r.name in rep2["without_ground_truth"]
