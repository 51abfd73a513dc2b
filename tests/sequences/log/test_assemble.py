"""Frame assembly across topics at different rates (sequences.log.assemble)."""

from __future__ import annotations

import numpy as np

from rho_track.geo import yaw_error
from sequences.log.assemble import FrameAssembler, interpolate_pose
from sequences.log.schema import FixMsg, ImageMsg, PoseMsg

S = 1_000_000_000


def _truth(t: int) -> np.ndarray:
    """A constant-rate turn through north: x, y linear, yaw 340 -> 20 deg over 4 s."""
    s = t / S
    return np.array([2.0 * s, -0.5 * s + 1.0, (340.0 + 10.0 * s) % 360.0])


def _stream(images_hz: float, odom_hz: float, gps_hz: float, seconds: float):
    msgs = []
    for hz, role in ((images_hz, "image"), (odom_hz, "odom"), (gps_hz, "gps")):
        for k in range(int(seconds * hz) + 1):
            t = round(k * S / hz)
            if role == "image":
                msgs.append((t, 1, role, ImageMsg(t, "jpeg", b"")))
            elif role == "odom":
                msgs.append((t, 0, role, PoseMsg(t, "odom", _truth(t))))
            else:
                msgs.append((t, 0, role, FixMsg(t, 60.0, 25.0, 0.0, np.eye(3))))
    msgs.sort(key=lambda m: (m[0], m[1]))
    return [(r, m) for _, _, r, m in msgs]


def test_interpolation_and_nearest_fix_at_other_rates() -> None:
    asm = FrameAssembler({"odom", "gps"}, max_gap_ns=S)
    out = []
    for role, m in _stream(10.0, 3.0, 1.0, 4.0):
        out += asm.push(role, m)
    out += asm.finish()
    assert len(out) == 41
    for a in out:
        t = a.image.timestamp_ns
        want = _truth(t)
        assert a.odom is not None
        np.testing.assert_allclose(a.odom[:2], want[:2], atol=1e-9)  # linear motion: exact
        assert yaw_error(a.odom[2], want[2]) < 1e-9  # across the 360 -> 0 wrap too
        assert a.gps is not None
        assert abs(a.gps.timestamp_ns - t) <= S // 2  # the nearest fix at 1 Hz


def test_pending_frames_stay_bounded_when_a_topic_stops() -> None:
    """GPS stops after 1 s of a 60 s stream: images must not pile up waiting for it."""
    asm = FrameAssembler({"odom", "gps"}, max_gap_ns=S)
    peak, n = 0, 0
    for role, m in _stream(30.0, 30.0, 1.0, 60.0):
        if role == "gps" and m.timestamp_ns > S:
            continue
        n += len(asm.push(role, m))
        peak = max(peak, len(asm._pending), *(len(q) for q in asm._aux.values()))
    out = asm.finish()
    n += len(out)
    assert n == 1801
    assert peak <= 32  # about one max_gap of images at 30 Hz
    assert asm.stats.missing["gps"] == 1801 - 61  # frames more than 1 s after the last fix


def test_non_monotonic_and_nan_samples_are_counted() -> None:
    asm = FrameAssembler({"odom"}, max_gap_ns=S)
    pushes = [
        ("odom", PoseMsg(0, "odom", np.zeros(3))),
        ("image", ImageMsg(0, "jpeg", b"")),
        ("image", ImageMsg(0, "jpeg", b"")),  # same timestamp again
        ("odom", PoseMsg(S // 2, "odom", np.array([np.nan, 0.0, 0.0]))),
        ("odom", PoseMsg(S, "odom", np.array([1.0, 0.0, 0.0]))),
        ("odom", PoseMsg(S // 4, "odom", np.array([9.0, 9.0, 0.0]))),  # back in time
        ("image", ImageMsg(S // 2, "jpeg", b"")),
    ]
    out = [a for r, m in pushes for a in asm.push(r, m)] + asm.finish()
    assert [a.image.timestamp_ns for a in out] == [0, S // 2]
    np.testing.assert_allclose(out[1].odom, [0.5, 0.0, 0.0])
    assert asm.stats.non_monotonic_images == 1
    assert asm.stats.skipped == {"odom: NaN values": 1, "odom: non-monotonic timestamp": 1}


def test_interpolate_pose_takes_the_short_arc() -> None:
    p = interpolate_pose(5, 0, np.array([0.0, 0.0, 350.0]), 10, np.array([10.0, 2.0, 30.0]))
    np.testing.assert_allclose(p, [5.0, 1.0, 10.0])
