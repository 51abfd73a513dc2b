"""Write -> read round trips of Foxglove protobuf logs, checked also by independent readers."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import zstandard
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import NonSeekingReader
from mcap_protobuf.decoder import DecoderFactory

from rho_track.errors import LogError
from sequences import LogWriter, open_log, write_log
from sequences.log.schema import (
    METADATA_NAME,
    quaternion_to_yaw,
    yaw_to_quaternion,
)
from tests.sequences.log.fixtures import T0, make_frames, make_meta


def _assert_same_frames(got, want, *, jpeg: bool = True) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.timestamp_ns == w.timestamp_ns  # exact, ns
        np.testing.assert_allclose(g.odom, w.odom, atol=1e-9)
        np.testing.assert_allclose(g.ground_truth, w.ground_truth, atol=1e-9)
        assert g.gps.timestamp_ns == w.gps.timestamp_ns
        assert (g.gps.lat, g.gps.lon, g.gps.alt) == (w.gps.lat, w.gps.lon, w.gps.alt)
        np.testing.assert_allclose(g.gps.xy, w.gps.xy, atol=1e-6)
        np.testing.assert_array_equal(g.gps.covariance_enu, w.gps.covariance_enu)
        assert g.camera.model == w.camera.model
        assert (g.camera.width, g.camera.height) == (w.camera.width, w.camera.height)
        if w.camera.K is not None:
            np.testing.assert_array_equal(g.camera.K, w.camera.K)
            assert g.camera.D == w.camera.D
        if g.image is not None:
            assert g.image.shape == w.image.shape and g.image.dtype == np.uint8
            err = np.abs(g.image.astype(int) - w.image.astype(int))
            if jpeg:
                assert err.mean() < 4.0  # JPEG at quality 90 on a smooth image
            else:
                assert err.max() == 0


@pytest.mark.parametrize("model", ["pinhole", "equirectangular"])
def test_round_trip(tmp_path: Path, model: str) -> None:
    frames = make_frames(6, seed=1, model=model)
    meta = make_meta(model)
    path = write_log(tmp_path / "seq.mcap", meta, frames)
    reader = open_log(path)
    assert reader.family == "foxglove"
    assert reader.meta == meta  # floats via repr: bit-exact
    assert len(reader) == 6
    got = list(reader)
    assert [f.index for f in got] == list(range(6))
    _assert_same_frames(got, frames)
    assert reader.has_role("calibration") == (model == "pinhole")


def test_png_is_lossless_and_undecoded_read_has_sizes(tmp_path: Path) -> None:
    frames = make_frames(3, seed=2)
    path = write_log(tmp_path / "png.mcap", make_meta(), frames, image_format="png")
    _assert_same_frames(list(open_log(path)), frames, jpeg=False)
    lazy = list(open_log(path, decode_images=False))
    assert all(f.image is None for f in lazy)
    assert [(f.camera.width, f.camera.height) for f in lazy] == [(64, 48)] * 3
    assert all(f.extra["image_bytes"][:4] == b"\x89PNG" for f in lazy)


def test_quaternion_convention() -> None:
    # yaw 0 (north) = ENU angle 90 deg: a rotation of +90 deg about z.
    x, y, z, w = yaw_to_quaternion(0.0)
    assert (x, y) == (0.0, 0.0)
    np.testing.assert_allclose([z, w], [np.sin(np.pi / 4), np.cos(np.pi / 4)])
    for yaw in [0.0, 1e-12, 45.0, 90.0, 179.99, 180.0, 270.0, 359.999999]:
        back = quaternion_to_yaw(*yaw_to_quaternion(yaw))
        assert 0.0 <= back < 360.0
        assert abs((back - yaw + 180) % 360 - 180) < 1e-9


def test_writer_is_atomic(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    frames = make_frames(3)
    with pytest.raises(RuntimeError, match="boom"), LogWriter(out, make_meta()) as w:
        w.write(frames[0])
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    # A frame going back in time is a LogError, and nothing is left behind either.
    with pytest.raises(LogError, match="not after"), LogWriter(out, make_meta()) as w:
        w.write(frames[1])
        w.write(frames[0])
    assert list(tmp_path.iterdir()) == []


def test_extra_topics_are_written_and_ignored_by_frames(tmp_path: Path) -> None:
    frames = make_frames(3)
    out = tmp_path / "out.mcap"
    with LogWriter(out, make_meta()) as w:
        for f in frames:
            w.write(f)
            w.write_pose("/rho/pose/per_frame", f.timestamp_ns, f.ground_truth + 1.0)
            w.write_fix("/rho/fix/per_frame", f.timestamp_ns, f.gps.lat, f.gps.lon)
    reader = open_log(out)
    topics = {t: (s, n) for t, s, _, n in reader.channels()}
    assert topics["/rho/pose/per_frame"] == ("foxglove.PoseInFrame", 3)
    assert topics["/rho/fix/per_frame"] == ("foxglove.LocationFix", 3)
    _assert_same_frames(list(reader), frames)
    # The same machinery reads the output topic as ground truth, by topic override.
    over = list(open_log(out, topics={"ground_truth": "/rho/pose/per_frame"}))
    np.testing.assert_allclose(
        [f.ground_truth for f in over], [f.ground_truth + 1.0 for f in frames], atol=1e-9
    )


# ---------------------------------------------------------------- independent readers


def _records(buf: bytes):
    """MCAP records per the specification (opcode u8, length u64, body)."""
    assert buf[:8] == b"\x89MCAP0\r\n" and buf[-8:] == b"\x89MCAP0\r\n"
    i = 8
    while i < len(buf) - 8:
        op, n = struct.unpack_from("<BQ", buf, i)
        yield op, buf[i + 9 : i + 9 + n]
        i += 9 + n


def _str(b: bytes, i: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, i)
    return b[i + 4 : i + 4 + n].decode(), i + 4 + n


def test_second_reader_from_the_specification(tmp_path: Path) -> None:
    """A hand-written MCAP parser (not the mcap package) and protobuf classes built from
    the schemas embedded in the file: zstd chunks, log_time = publish_time = the message
    timestamp, and the metadata record."""
    from google.protobuf.descriptor_pool import DescriptorPool
    from google.protobuf.message_factory import GetMessageClass

    frames = make_frames(4, seed=3)
    path = write_log(tmp_path / "a.mcap", make_meta(), frames)
    buf = path.read_bytes()
    schemas, channels, messages, metadata, compressions = {}, {}, [], {}, set()

    def handle(op: int, body: bytes) -> None:
        if op == 0x03:  # schema
            (sid,) = struct.unpack_from("<H", body, 0)
            name, i = _str(body, 2)
            enc, i = _str(body, i)
            (n,) = struct.unpack_from("<I", body, i)
            schemas[sid] = (name, enc, body[i + 4 : i + 4 + n])
        elif op == 0x04:  # channel
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, i = _str(body, 4)
            enc, i = _str(body, i)
            channels[cid] = (topic, sid, enc)
        elif op == 0x05:  # message
            cid, _seq, log_t, pub_t = struct.unpack_from("<HIQQ", body, 0)
            messages.append((cid, log_t, pub_t, body[22:]))
        elif op == 0x0C:  # metadata
            name, i = _str(body, 0)
            (n,) = struct.unpack_from("<I", body, i)
            j, end, kv = i + 4, i + 4 + n, {}
            while j < end:
                k, j = _str(body, j)
                v, j = _str(body, j)
                kv[k] = v
            metadata[name] = kv

    for op, body in _records(buf):
        if op == 0x06:  # chunk: start, end, uncompressed size, crc, compression, records
            _, _, usize, _ = struct.unpack_from("<QQQI", body, 0)
            comp, i = _str(body, 28)
            compressions.add(comp)
            (n,) = struct.unpack_from("<Q", body, i)
            inner = zstandard.ZstdDecompressor().decompress(body[i + 8 : i + 8 + n], usize)
            j = 0
            while j < len(inner):
                iop, m = struct.unpack_from("<BQ", inner, j)
                handle(iop, inner[j + 9 : j + 9 + m])
                j += 9 + m
        else:
            handle(op, body)

    assert compressions == {"zstd"}
    assert metadata[METADATA_NAME]["origin_lat"] == repr(make_meta().origin_lat)
    pool, classes = DescriptorPool(), {}
    for sid, (name, enc, data) in schemas.items():
        assert enc == "protobuf"
        for fd in FileDescriptorSet.FromString(data).file:
            try:
                pool.Add(fd)
            except TypeError:  # shared dependency already added
                pass
        classes[sid] = GetMessageClass(pool.FindMessageTypeByName(name))
    by_topic: dict[str, list] = {}
    for cid, log_t, pub_t, data in messages:
        topic, sid, enc = channels[cid]
        assert enc == "protobuf"
        msg = classes[sid].FromString(data)
        stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
        assert log_t == pub_t == stamp
        by_topic.setdefault(topic, []).append(msg)
    assert [len(by_topic[t]) for t in ("/camera/image", "/gps", "/odom")] == [4, 4, 4]
    assert [m.timestamp.seconds * 10**9 + m.timestamp.nanos for m in by_topic["/camera/image"]] == [
        f.timestamp_ns for f in frames
    ]
    gt = by_topic["/ground_truth/pose"][2]
    assert gt.frame_id == "map" and by_topic["/odom"][0].frame_id == "odom"
    th = np.radians(90.0 - frames[2].ground_truth[2])
    np.testing.assert_allclose(
        [gt.pose.orientation.z, gt.pose.orientation.w], [np.sin(th / 2), np.cos(th / 2)], atol=1e-12
    )
    assert by_topic["/camera/image"][0].format == "jpeg"
    assert by_topic["/camera/image"][0].data[:2] == b"\xff\xd8"


def test_mcap_reader_with_dynamic_protobuf_decoder_and_crcs(tmp_path: Path) -> None:
    """mcap's non-seeking reader validates every chunk CRC and the data-section CRC; the
    protobuf decoder factory builds classes from the embedded schemas (not the generated
    foxglove classes our reader uses)."""
    frames = make_frames(3, seed=4)
    path = write_log(tmp_path / "b.mcap", make_meta(), frames)
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        seen = [
            (ch.topic, msg.log_time, dec)
            for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False)
        ]
    fixes = [d for t, _, d in seen if t == "/gps"]
    assert [(d.latitude, d.longitude) for d in fixes] == [(f.gps.lat, f.gps.lon) for f in frames]
    assert min(t for _, t, _ in seen) == T0
