"""Reading what ``localize`` wrote: a result log (either output format) as per-frame
arrays, the one view of a result that ``report``, ``export`` and the Python API share.

Frames are the image timestamps; truth is the ground-truth topic; tracks are
/rho/pose/{per_frame,filtered,smoothed}, their position covariance from /rho/fix/* (ENU,
m^2, NaN where a fix states none), joined 1:1 on the frame timestamp; plus ``gps``: each
frame's fix (the latest at or before it, at most 1 s old) as a position-only track (yaw
NaN), so a user sees what the localizer gains over raw GPS.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from numpy.typing import NDArray

from rho_track.errors import LogError
from rho_track.geo import LocalFrame
from rho_track.pipeline.keys import (
    GPS_TRACK,
    LOG_TOPIC,
    STATE_TOPIC,
    TRACKS,
    fix_topic,
    pose_topic,
)
from sequences import open_log
from sequences.log.reader import DATA_ERRORS
from sequences.log.schema import fix_covariance, quaternion_to_yaw

F64 = NDArray[np.float64]
_GPS_MAX_AGE_NS = 1_000_000_000  # a frame's fix: the latest at or before it, this recent


@dataclass
class ResultLog:
    """One localized log: per frame (in time order) truth and each track, NaN = none."""

    path: Path
    name: str
    timestamps_ns: NDArray[np.int64]
    truth: F64  # [N x 3] (x_m, y_m, yaw_deg) in the log's ENU frame
    tracks: dict[str, F64]  # track -> [N x 3]; "gps": the frame's fix, yaw NaN
    gps_xy: F64  # [M x 2] every fix, in the log's ENU frame
    settings: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)  # the /rho/log record
    origin: tuple[float, float] = (0.0, 0.0)
    covariance: dict[str, F64] = field(default_factory=dict)  # track -> [N x 2 x 2] m^2
    notes: list[str] = field(default_factory=list)  # what a reader of the numbers must know
    gps_covariance: F64 = field(default_factory=lambda: np.zeros((0, 2, 2)))  # [M x 2 x 2]
    gps_t: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))  # [M]
    states: list[str] = field(default_factory=list)  # per frame: searching | localized | ""

    @property
    def has_truth(self) -> bool:
        return bool(np.isfinite(self.truth).all(axis=1).any())

    @property
    def seconds(self) -> F64:
        """Per frame, seconds since the first frame."""
        if not len(self.timestamps_ns):
            return np.zeros(0)
        return (self.timestamps_ns - self.timestamps_ns[0]).astype(np.float64) * 1e-9

    def sigma_m(self, track: str) -> F64:
        """Per frame, the horizontal 1-sigma (RMS of east and north, m) of ``track``'s
        position, NaN where unknown."""
        c = self.covariance.get(track)
        if c is None:
            return np.full(len(self.timestamps_ns), np.nan)
        return np.sqrt(0.5 * (c[:, 0, 0] + c[:, 1, 1]))


def _pose(m: Any) -> F64:
    """Pose2 of a decoded pose message: foxglove.PoseInFrame, or a ROS 2 message carrying
    ``pose.pose`` (PoseWithCovarianceStamped, Odometry) or ``pose`` (PoseStamped)."""
    p = m.pose.pose if hasattr(m.pose, "pose") else m.pose
    q = p.orientation
    return np.array([p.position.x, p.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])


def _cov_xy(m: Any) -> F64:
    """The [2 x 2] east-north covariance (m^2) of a decoded LocationFix or NavSatFix,
    NaN if unknown."""
    cov = fix_covariance(list(m.position_covariance), int(m.position_covariance_type))
    return cov[:2, :2]


class Decoders:
    """Decoded messages of either family (mcap-protobuf-support, mcap-ros2-support)."""

    def __init__(self, family: str) -> None:
        self._factory = Ros2Decoders() if family == "ros2" else ProtobufDecoders()
        self._cache: dict[int, Any] = {}

    def __call__(self, schema: Schema | None, channel: Channel, data: bytes) -> Any:
        fn = self._cache.get(channel.id)
        if fn is None:
            fn = self._factory.decoder_for(channel.message_encoding, schema)
            if fn is None:
                raise LogError(f"no decoder for topic {channel.topic}")
            self._cache[channel.id] = fn
        return fn(data)


def summary_record(message: Any) -> dict[str, Any]:
    """The JSON record of a decoded /rho/log message (foxglove.Log or std_msgs/String)."""
    text = message.message if hasattr(message, "message") else message.data
    return dict(json.loads(text))


def result_notes(extra: dict[str, str]) -> list[str]:
    """What the metadata says a reader of a result's numbers must know."""
    notes = []
    if extra.get("origin_source") == "first_gps_fix":
        notes.append(
            "ENU origin at the first GPS fix (no rho_track metadata in the log, no --origin)"
        )
    elif extra.get("origin_source") == "given":
        notes.append("ENU origin as given with --origin (no rho_track metadata in the log)")
    if extra.get("ground_truth_refused"):
        notes.append(f"ground truth refused: {extra['ground_truth_refused']}")
    if extra.get("odometry_source") == "simulated_from_ground_truth":
        notes.append(
            "odometry simulated from the ground truth (import --simulate-odometry): the "
            "filtered and smoothed numbers are optimistic"
        )
    return notes


def read_result(path: str | os.PathLike[str], topics: Mapping[str, str] | None = None) -> ResultLog:
    """The frames, truth, GPS and tracks of a log written by ``localize`` (``topics``:
    role -> topic where its input topics have other names)."""
    p = Path(path)
    reader = open_log(p, decode_images=False, topics=topics)  # checks it is a sequence log
    meta, tp = reader.meta, reader.topics
    frame_t: list[int] = []
    poses: dict[str, dict[int, F64]] = {k: {} for k in ("truth", *TRACKS)}
    covs: dict[str, dict[int, F64]] = {k: {} for k in TRACKS}
    topic_of = {tp.ground_truth: "truth", **{pose_topic(k): k for k in TRACKS}}
    fix_of = {fix_topic(k): k for k in TRACKS}
    fixes: list[tuple[float, float]] = []
    fix_cov: list[F64] = []
    fix_t: list[int] = []
    summary: dict[str, Any] = {}
    state_of: dict[int, str] = {}
    decode = Decoders(reader.family)
    try:
        with open(p, "rb") as f:
            for schema, ch, msg in make_reader(f).iter_messages(log_time_order=True):
                if ch.topic == tp.image:
                    frame_t.append(msg.log_time)
                elif ch.topic in topic_of:
                    poses[topic_of[ch.topic]][msg.log_time] = _pose(decode(schema, ch, msg.data))
                elif ch.topic in fix_of:
                    covs[fix_of[ch.topic]][msg.log_time] = _cov_xy(decode(schema, ch, msg.data))
                elif ch.topic == tp.gps:
                    fx = decode(schema, ch, msg.data)
                    fixes.append((fx.latitude, fx.longitude))
                    fix_cov.append(_cov_xy(fx))
                    fix_t.append(msg.log_time)
                elif ch.topic == LOG_TOPIC:
                    summary = summary_record(decode(schema, ch, msg.data))
                elif ch.topic == STATE_TOPIC:
                    m = decode(schema, ch, msg.data)
                    state_of[msg.log_time] = str(getattr(m, "message", getattr(m, "data", "")))
    except DATA_ERRORS as e:
        raise LogError(f"{p}: unreadable result log ({type(e).__name__}: {e})") from None
    if not any(poses[k] for k in TRACKS):
        raise LogError(f"{p}: no /rho/pose/* topics (run rho-track localize on it first)")
    t = np.array(sorted(set(frame_t)), np.int64)
    nan3, nan22 = np.full(3, np.nan), np.full((2, 2), np.nan)

    def column(d: dict[int, F64]) -> F64:
        return np.array([d.get(int(ti), nan3) for ti in t]).reshape(-1, 3)

    enu = LocalFrame(meta.origin_lat, meta.origin_lon)
    gps = np.asarray(enu.to_enu_xy(*np.array(fixes).T)) if fixes else np.zeros((0, 2))
    gps = gps.reshape(-1, 2)
    gps_t = np.asarray(fix_t, np.int64)
    fix_of_frame = _fix_index(t, gps_t)
    settings = json.loads(meta.extra.get("localize", "{}"))
    tracks = {k: column(poses[k]) for k in TRACKS if poses[k]}
    tracks[GPS_TRACK] = _at_frames(fix_of_frame, gps, (3,))
    cov = {
        k: np.array([covs[k].get(int(ti), nan22) for ti in t]).reshape(-1, 2, 2)
        for k in TRACKS
        if poses[k]
    }
    gps_cov = np.array(fix_cov).reshape(-1, 2, 2)
    cov[GPS_TRACK] = _at_frames(fix_of_frame, gps_cov, (2, 2))
    return ResultLog(
        p, meta.name or p.name.removesuffix(".mcap"), t, column(poses["truth"]),
        tracks, gps, settings, summary, (meta.origin_lat, meta.origin_lon),
        cov, result_notes(meta.extra), gps_cov, gps_t, [state_of.get(int(ti), "") for ti in t],
    )  # fmt: skip


def _fix_index(frame_t: NDArray[np.int64], fix_t: NDArray[np.int64]) -> NDArray[np.int64]:
    """Per frame, the index of the latest fix at or before it (at most 1 s old), -1 if
    none."""
    out = np.full(len(frame_t), -1, np.int64)
    if not len(fix_t):
        return out
    order = np.argsort(fix_t, kind="stable")
    ft = fix_t[order]
    j = np.searchsorted(ft, frame_t, side="right") - 1
    ok = (j >= 0) & (frame_t - ft[np.maximum(j, 0)] <= _GPS_MAX_AGE_NS)
    out[ok] = order[j[ok]]
    return out


def _at_frames(j: NDArray[np.int64], values: F64, shape: tuple[int, ...]) -> F64:
    """Per frame the value of its fix ``j`` (``_fix_index``; a position fills the first
    two of 3 columns, yaw NaN), NaN without one."""
    out = np.full((len(j), *shape), np.nan)
    ok = j >= 0
    out[ok, ..., : values.shape[-1]] = values[j[ok]]
    return out
