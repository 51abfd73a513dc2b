"""Bad input: each case is a clear LogError (the CLI's exit code 2, tests/cli/) or a warning."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap_protobuf.writer import Writer as ProtobufWriter

from rho_track.errors import LogError, RhoTrackError
from sequences import open_log, write_log
from sequences.log.foxglove import (
    compressed_image_msg,
    location_fix_msg,
    pose_in_frame_msg,
    timestamp_msg,
)
from sequences.log.schema import METADATA_NAME, meta_to_record
from sequences.log.writer import encode_image
from tests.sequences.log.fixtures import T0, make_frames, make_meta, write_ros2_log


def _read_all(path: Path) -> int:
    return sum(1 for _ in open_log(path))


def _raw_log(path: Path, messages, meta=True) -> Path:
    """A log written message by message, bypassing LogWriter's checks."""
    with open(path, "wb") as f, ProtobufWriter(f) as w:
        if meta:
            w.add_metadata(METADATA_NAME, meta_to_record(make_meta("equirectangular")))
        for topic, msg, t in messages:
            w.write_message(topic, msg, log_time=t, publish_time=t)
    return path


@pytest.fixture(scope="module")
def good_log(tmp_path_factory) -> bytes:
    frames = make_frames(6, seed=5, model="equirectangular")
    p = tmp_path_factory.mktemp("good") / "good.mcap"
    # Small chunks: several chunks, so truncation can land between and inside them.
    return write_log(p, make_meta("equirectangular"), frames, chunk_size=4096).read_bytes()


def test_not_mcap_and_missing(tmp_path: Path) -> None:
    (tmp_path / "a.mcap").write_text("hello, not an mcap file at all\n")
    with pytest.raises(LogError, match="not an MCAP file"):
        open_log(tmp_path / "a.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(LogError, match="not an MCAP file"):
        open_log(tmp_path / "empty.mcap")
    with pytest.raises(LogError, match="no such file"):
        open_log(tmp_path / "missing.mcap")


def test_truncated_log_reads_the_valid_prefix(tmp_path: Path, good_log: bytes, caplog) -> None:
    p = tmp_path / "cut.mcap"
    p.write_bytes(good_log[: len(good_log) // 3])
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        r = open_log(p)
        frames = list(r)
    assert r.truncated and r.meta == make_meta("equirectangular")  # metadata comes first
    assert 1 <= len(frames) < 6 and len(r) >= len(frames)
    assert [f.timestamp_ns for f in frames] == [T0 + i * 100_000_000 for i in range(len(frames))]
    assert f"recovered {len(frames)} frame(s)" in caplog.text


@pytest.fixture(scope="module")
def good_ros2_log(tmp_path_factory) -> bytes:
    frames = make_frames(4, seed=5)
    p = tmp_path_factory.mktemp("good") / "ros2.mcap"
    return write_ros2_log(
        p, frames, make_meta(), [encode_image(f.image) for f in frames]
    ).read_bytes()


@pytest.mark.parametrize("family", ["foxglove", "ros2"])
@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_truncation_or_corruption_raises_only_rho_track_errors(
    tmp_path: Path, good_log: bytes, good_ros2_log: bytes, family: str, data
) -> None:
    buf = bytearray(good_log if family == "foxglove" else good_ros2_log)
    if data.draw(st.booleans(), label="truncate"):
        buf = buf[: data.draw(st.integers(0, len(buf) - 1), label="cut")]
    else:
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            i = data.draw(st.integers(0, len(buf) - 1), label="offset")
            buf[i] = data.draw(st.integers(0, 255), label="byte")
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(buf))
    try:
        r = open_log(p)
        len(r)
        for f in r:
            assert f.image is not None and f.image.ndim == 3
    except RhoTrackError:
        pass


def test_missing_image_topic_and_unknown_schema(tmp_path: Path) -> None:
    fix = location_fix_msg(T0, 60.0, 25.0, 0.0)
    p = _raw_log(tmp_path / "noimg.mcap", [("/gps", fix, T0)])
    with pytest.raises(LogError, match=r"no image topic \(looked for /camera/image"):
        open_log(p)
    p = _raw_log(tmp_path / "fiximg.mcap", [("/camera/image", fix, T0)])
    with pytest.raises(
        LogError,
        match=r"schema 'foxglove\.LocationFix'.*expected foxglove\.CompressedImage or "
        r"foxglove\.RawImage",
    ):
        open_log(p)
    # a raw image is an image: 1 x 1 rgb8 reads as its three bytes
    raw = RawImage(
        timestamp=timestamp_msg(T0), width=1, height=1, encoding="rgb8", step=3, data=b"abc"
    )
    p = _raw_log(tmp_path / "raw.mcap", [("/camera/image", raw, T0)])
    (frame,) = open_log(p, origin=(60.0, 25.0))
    assert frame.image is not None and frame.image.tolist() == [[[97, 98, 99]]]
    img = compressed_image_msg(T0, b"\xff\xd8")
    p = _raw_log(tmp_path / "gpsimg.mcap", [("/camera/image", img, T0), ("/gps", img, T0)])
    with pytest.raises(LogError, match=r"topic /gps has schema 'foxglove\.CompressedImage'"):
        open_log(p)


def test_missing_gps_warns_and_bad_images_are_counted(tmp_path: Path, caplog) -> None:
    frames = make_frames(4, seed=6, model="equirectangular")
    good = [open_log(write_log(tmp_path / "g.mcap", make_meta("equirectangular"), frames))]
    jpegs = [f.extra["image_bytes"] for f in good[0]]
    msgs = []
    for i, (f, data) in enumerate(zip(frames, jpegs, strict=True)):
        msgs.append(("/odom", pose_in_frame_msg(f.timestamp_ns, f.odom, "odom"), f.timestamp_ns))
        body = b"\xff\xd8garbage" if i == 2 else data
        msgs.append(("/camera/image", compressed_image_msg(f.timestamp_ns, body), f.timestamp_ns))
    p = _raw_log(tmp_path / "nogps.mcap", msgs)
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        got = list(open_log(p))
    assert "no gps topic /gps" in caplog.text
    assert "skipped 1 image: does not decode" in caplog.text
    assert [f.timestamp_ns for f in got] == [frames[i].timestamp_ns for i in (0, 1, 3)]
    assert all(f.gps is None for f in got)
    bad = [
        ("/camera/image", compressed_image_msg(T0 + i, b"not an image"), T0 + i) for i in range(3)
    ]
    with pytest.raises(LogError, match="no usable frames"):
        _read_all(_raw_log(tmp_path / "allbad.mcap", bad))


def test_non_monotonic_timestamps_and_nan_coordinates(tmp_path: Path, caplog) -> None:
    frames = make_frames(3, seed=9, model="equirectangular")
    jpegs = [
        f.extra["image_bytes"]
        for f in open_log(write_log(tmp_path / "g.mcap", make_meta("equirectangular"), frames))
    ]
    # Message timestamps (not log times) go back at the third image; one fix has NaNs.
    stamps = [T0, T0 + 200, T0 + 100]
    msgs = [
        ("/gps", location_fix_msg(T0, np.nan, np.nan, 0.0), T0),
        ("/gps", location_fix_msg(T0 + 150, 60.1699, 24.9384, 0.0), T0 + 150),
    ]
    for k, (s, data) in enumerate(zip(stamps, jpegs, strict=True)):
        msgs.append(("/camera/image", compressed_image_msg(s, data), T0 + 1000 * (k + 1)))
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        got = list(open_log(_raw_log(tmp_path / "nm.mcap", msgs)))
    assert [f.timestamp_ns for f in got] == [T0, T0 + 200]
    assert "dropped 1 image(s) whose timestamp is not after the previous one" in caplog.text
    assert "skipped 1 gps: NaN values" in caplog.text
    assert got[0].gps is not None and np.isfinite(got[0].gps.lat)


def test_bad_metadata_is_a_log_error(tmp_path: Path) -> None:
    p = tmp_path / "m.mcap"
    with open(p, "wb") as f, ProtobufWriter(f) as w:
        w.add_metadata(
            METADATA_NAME, {"origin_lat": "nan", "origin_lon": "1", "camera_model": "pinhole"}
        )
        w.write_message(
            "/camera/image", compressed_image_msg(T0, b""), log_time=T0, publish_time=T0
        )
    with pytest.raises(LogError, match="not a valid latitude"):
        open_log(p)
