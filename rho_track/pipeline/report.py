"""``rho-track report``: metrics and plots of localized logs (docs/ARCHITECTURE.md, Metrics;
Command line and reports).

Reads the MCAP logs ``localize`` wrote (either output format): frames are the image
timestamps, truth is the ground-truth topic, tracks are /rho/pose/{per_frame,filtered,
smoothed} (and their 1-sigma from /rho/fix/*), joined 1:1 on the frame timestamp, plus
``gps``: each frame's fix (the latest at or before it, at most 1 s old) as a
position-only track, so a user sees what the localizer gains over raw GPS (its
orientation entries are null). A frame a track has no pose for counts as a failure in
every recall (PR, OR, LatR, LonR) and as "not localized" in time-to-localize; median
errors and ATE are over the frames the track estimated (``frames_estimated`` says how
many). Several logs are aggregated frame by frame; time-to-localize is the worst over the
sequences (-1 if one never stays below 5 m), with each sequence's value in
``per_sequence``. Logs without ground truth (the normal case for real data) are described
per log instead (``without_ground_truth``): the frames each track estimated, the
distribution of its offsets to the GPS fixes and of its own 1-sigma; ``notes`` carry
what the logs' metadata says a reader must know (origin at the first fix, refused ground
truth, odometry simulated from the ground truth).

Writes into DIR: ``report.json`` (docs/ARCHITECTURE.md, Command line and reports, plus
``per_sequence``, ``without_ground_truth``, ``notes``, ``counts``, ``timings_s``),
``report.md`` (the recall table, the no-truth tables, the notes), and PNGs:
``trajectory_<seq>.png`` (truth, GPS, per_frame, filtered, smoothed over the OSM raster),
``errors_<seq>.png`` (position and yaw error vs frame) or, without truth,
``gps_offsets_<seq>.png`` (offset to GPS and 1-sigma vs frame, offset distribution), and
``recall.png`` (recall vs threshold, logs with truth)."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from numpy.typing import NDArray

from rho_track._logger import logger
from rho_track.errors import LogError, RhoTrackError
from rho_track.geo import LocalFrame
from rho_track.io_utils import atomic_write_text
from rho_track.metrics import markdown_table, pose_errors, summarize, time_to_localize
from rho_track.osm.map import OsmMap, load_map
from rho_track.osm.render import write_png
from rho_track.pipeline.keys import (
    GPS_TRACK,
    LOG_TOPIC,
    RECALL_KEYS,
    REPORT_TRACKS,
    TRACKS,
    fix_topic,
    pose_topic,
)
from rho_track.pipeline.plots import (
    COLOURS,
    Series,
    line_chart,
    side_by_side,
    stack,
    trajectory_plot,
)
from sequences import open_log
from sequences.log.reader import DATA_ERRORS
from sequences.log.schema import fix_covariance, quaternion_to_yaw

F64 = NDArray[np.float64]
_GPS_MAX_AGE_NS = 1_000_000_000  # a frame's fix: the latest at or before it, this recent
KEYS = list(RECALL_KEYS)


@dataclass
class ResultLog:
    """One localized log: per frame (in time order) truth and each track, NaN = none."""

    path: Path
    name: str
    timestamps_ns: NDArray[np.int64]
    truth: F64  # [N x 3]
    tracks: dict[str, F64]  # track -> [N x 3]; "gps": the frame's fix, yaw NaN
    gps_xy: F64  # [M x 2] every fix, in the log's ENU frame
    settings: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)  # the /rho/log record
    origin: tuple[float, float] = (0.0, 0.0)
    sigma_m: dict[str, F64] = field(default_factory=dict)  # track -> [N] fix 1-sigma, m
    notes: list[str] = field(default_factory=list)  # what a reader of the numbers must know

    @property
    def has_truth(self) -> bool:
        return bool(np.isfinite(self.truth).all(axis=1).any())


def _pose(m: Any) -> F64:
    """Pose2 of a decoded pose message: foxglove.PoseInFrame, or a ROS 2 message carrying
    ``pose.pose`` (PoseWithCovarianceStamped, Odometry) or ``pose`` (PoseStamped)."""
    p = m.pose.pose if hasattr(m.pose, "pose") else m.pose
    q = p.orientation
    return np.array([p.position.x, p.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])


def _sigma(m: Any) -> float:
    """The horizontal 1-sigma (RMS of east and north) of a decoded LocationFix or
    NavSatFix, NaN if unknown."""
    cov = fix_covariance(list(m.position_covariance), int(m.position_covariance_type))
    return float(np.sqrt(0.5 * (cov[0, 0] + cov[1, 1])))


class _Decoders:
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
    sigmas: dict[str, dict[int, float]] = {k: {} for k in TRACKS}
    topic_of = {tp.ground_truth: "truth", **{pose_topic(k): k for k in TRACKS}}
    fix_of = {fix_topic(k): k for k in TRACKS}
    fixes: list[tuple[float, float]] = []
    fix_t: list[int] = []
    summary: dict[str, Any] = {}
    decode = _Decoders(reader.family)
    try:
        with open(p, "rb") as f:
            for schema, ch, msg in make_reader(f).iter_messages(log_time_order=True):
                if ch.topic == tp.image:
                    frame_t.append(msg.log_time)
                elif ch.topic in topic_of:
                    poses[topic_of[ch.topic]][msg.log_time] = _pose(decode(schema, ch, msg.data))
                elif ch.topic in fix_of:
                    sigmas[fix_of[ch.topic]][msg.log_time] = _sigma(decode(schema, ch, msg.data))
                elif ch.topic == tp.gps:
                    fx = decode(schema, ch, msg.data)
                    fixes.append((fx.latitude, fx.longitude))
                    fix_t.append(msg.log_time)
                elif ch.topic == LOG_TOPIC:
                    m = decode(schema, ch, msg.data)
                    summary = json.loads(m.data if reader.family == "ros2" else m.message)
    except DATA_ERRORS as e:
        raise LogError(f"{p}: unreadable result log ({type(e).__name__}: {e})") from None
    if not any(poses[k] for k in TRACKS):
        raise LogError(f"{p}: no /rho/pose/* topics (run rho-track localize on it first)")
    t = np.array(sorted(set(frame_t)), np.int64)
    nan = np.full(3, np.nan)

    def column(d: dict[int, F64]) -> F64:
        return np.array([d.get(int(ti), nan) for ti in t]).reshape(-1, 3)

    enu = LocalFrame(meta.origin_lat, meta.origin_lon)
    gps = np.asarray(enu.to_enu_xy(*np.array(fixes).T)) if fixes else np.zeros((0, 2))
    settings = json.loads(meta.extra.get("localize", "{}"))
    tracks = {k: column(poses[k]) for k in TRACKS if poses[k]}
    tracks[GPS_TRACK] = _gps_track(t, np.asarray(fix_t, np.int64), gps.reshape(-1, 2))
    sigma = {k: np.array([sigmas[k].get(int(ti), np.nan) for ti in t]) for k in TRACKS if poses[k]}
    return ResultLog(
        p, meta.name or p.name.removesuffix(".mcap"), t, column(poses["truth"]),
        tracks, gps.reshape(-1, 2), settings, summary, (meta.origin_lat, meta.origin_lon),
        sigma, result_notes(meta.extra),
    )  # fmt: skip


def _gps_track(frame_t: NDArray[np.int64], fix_t: NDArray[np.int64], fix_xy: F64) -> F64:
    """Per frame ``[N x 3]``: the latest fix at or before the frame (at most 1 s old),
    yaw NaN; NaN without one."""
    out = np.full((len(frame_t), 3), np.nan)
    if not len(fix_t):
        return out
    order = np.argsort(fix_t, kind="stable")
    ft, fxy = fix_t[order], fix_xy[order]
    j = np.searchsorted(ft, frame_t, side="right") - 1
    ok = (j >= 0) & (frame_t - ft[np.maximum(j, 0)] <= _GPS_MAX_AGE_NS)
    out[ok, :2] = fxy[j[ok]]
    return out


def track_summary(est: F64, gt: F64, position_only: bool = False) -> dict[str, Any]:
    """The recall row of one track (missing poses = failures; medians over estimates).
    ``position_only`` (the GPS row): the orientation entries are None."""
    s = summarize(est, gt)
    ok = np.all(np.isfinite(est[:, :2] if position_only else est), axis=1)
    if ok.any():
        inner = summarize(est[ok], gt[ok])
        for k in ("median_position_error_m", "median_yaw_error_deg", "ate_m"):
            s[k] = inner[k]
    if position_only:
        for k in list(s):
            if k.startswith("OR@") or k == "median_yaw_error_deg":
                s[k] = None
    s["frames_estimated"] = int(ok.sum())
    return s


def _ttl(est: F64, gt: F64) -> int:
    return time_to_localize(pose_errors(est, gt)["position_m"])


def _stats(v: F64) -> dict[str, float] | None:
    if not len(v):
        return None
    return {
        "median": round(float(np.median(v)), 3),
        "p90": round(float(np.percentile(v, 90)), 3),
        "max": round(float(np.max(v)), 3),
    }


def offsets_to_gps(r: ResultLog, track: str) -> F64:
    """Per frame, the distance (m) from ``track``'s position to the frame's GPS fix; NaN
    where either is missing."""
    d = r.tracks[track][:, :2] - r.tracks[GPS_TRACK][:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def no_truth_summary(r: ResultLog) -> dict[str, Any]:
    """What can be said of a log without ground truth: per track, the frames estimated,
    the distribution of its offsets to the GPS fixes and of its own 1-sigma."""
    gps_ok = np.isfinite(r.tracks[GPS_TRACK][:, :2]).all(axis=1)
    out: dict[str, Any] = {"frames": len(r.timestamps_ns), "frames_with_gps": int(gps_ok.sum())}
    for k in TRACKS:
        if k not in r.tracks:
            continue
        ok = np.isfinite(r.tracks[k]).all(axis=1)
        d = offsets_to_gps(r, k)
        sig = r.sigma_m.get(k, np.full(len(r.timestamps_ns), np.nan))[ok]
        out[k] = {
            "frames_estimated": int(ok.sum()),
            "offset_to_gps_m": _stats(d[np.isfinite(d)]),
            "sigma_m": _stats(sig[np.isfinite(sig)]),
        }
    return out


def build_report(results: Sequence[ResultLog]) -> dict[str, Any]:
    """report.json's content (docs/ARCHITECTURE.md): the recall of the logs with ground
    truth (aggregated frame by frame, and ``per_sequence``), ``without_ground_truth`` for
    the others, ``notes`` (what a reader must know, per log), ``counts``, ``timings_s``."""
    with_gt = [r for r in results if r.has_truth]
    no_gt = [r for r in results if not r.has_truth]
    rep: dict[str, Any] = {"sequences": [r.name for r in with_gt], "frames": 0}
    if with_gt:
        rep.update(_recall(with_gt))
    else:
        rep["time_to_localize_frames"] = {}
        rep["per_sequence"] = {}
    if no_gt:
        rep["without_ground_truth"] = {r.name: no_truth_summary(r) for r in no_gt}
    rep["notes"] = {r.name: r.notes for r in results if r.notes}
    rep["counts"] = {r.name: r.summary.get("counts", {}) for r in results}
    rep["timings_s"] = {r.name: r.summary.get("timings_s", {}) for r in results}
    return rep


def _recall(with_gt: Sequence[ResultLog]) -> dict[str, Any]:
    tracks = [k for k in REPORT_TRACKS if any(k in r.tracks for r in with_gt)]
    nan = np.full(3, np.nan)
    rep: dict[str, Any] = {}
    per_seq: dict[str, Any] = {}
    gts, ests = [], {k: [] for k in tracks}  # type: ignore[var-annotated]
    for r in with_gt:
        ok = np.isfinite(r.truth).all(axis=1)
        gt = r.truth[ok]
        gts.append(gt)
        entry: dict[str, Any] = {"frames": int(ok.sum()), "time_to_localize_frames": {}}
        for k in tracks:
            est = r.tracks.get(k, np.tile(nan, (len(r.truth), 1)))[ok]
            ests[k].append(est)
            entry[k] = track_summary(est, gt, k == GPS_TRACK)
            entry["time_to_localize_frames"][k] = _ttl(est, gt)
        per_seq[r.name] = entry
    gt_all = np.concatenate(gts)
    rep["frames"] = len(gt_all)
    for k in tracks:
        rep[k] = track_summary(np.concatenate(ests[k]), gt_all, k == GPS_TRACK)
    ttl = {}
    for k in tracks:
        vals = [e["time_to_localize_frames"][k] for e in per_seq.values()]
        ttl[k] = -1 if min(vals) < 0 else max(vals)
    rep["time_to_localize_frames"] = ttl
    rep["per_sequence"] = per_seq
    return rep


def recall_table(rep: dict[str, Any]) -> str:
    """The Markdown recall table (one row per track) with median error and ATE."""
    rows = {k: rep[k] for k in REPORT_TRACKS if k in rep}
    return markdown_table(rows, [*KEYS, "median_position_error_m", "ate_m"])


def _no_truth_table(e: dict[str, Any]) -> str:
    def fmt(st: dict[str, float] | None) -> str:
        return "-" if st is None else f"{st['median']:.2f} / {st['p90']:.2f}"

    lines = [
        "| track | frames estimated | offset to GPS, median / p90 (m) "
        "| 1-sigma, median / p90 (m) |",
        "|---|---|---|---|",
    ]
    for k in TRACKS:
        if k in e:
            t = e[k]
            lines.append(
                f"| {k} | {t['frames_estimated']} / {e['frames']} | {fmt(t['offset_to_gps_m'])} "
                f"| {fmt(t['sigma_m'])} |"
            )
    return "\n".join(lines) + "\n"


def _markdown(rep: dict[str, Any], pngs: list[str]) -> str:
    lines = ["# rho-track report", ""]
    if rep["sequences"]:
        ttl = rep["time_to_localize_frames"]
        lines += [
            f"Sequences with ground truth: {', '.join(rep['sequences'])} ({rep['frames']} frames).",
            "Recall in % (error strictly below the threshold; a frame without an estimate is "
            "a failure); median position error and ATE (RMSE, no alignment) in metres.",
            "",
            recall_table(rep),
            "Time to localize (first frame after which the position error stays below 5 m; "
            "-1: never): " + ", ".join(f"{k} {v}" for k, v in ttl.items()) + ".",
            "",
        ]
        if len(rep["per_sequence"]) > 1:
            lines += ["## Per sequence", ""]
            for name, e in rep["per_sequence"].items():
                rows = {k: e[k] for k in REPORT_TRACKS if k in e}
                lines += [f"### {name}", "", markdown_table(rows, [*KEYS, "ate_m"])]
    no_gt = rep.get("without_ground_truth", {})
    if no_gt:
        lines += [
            "## Without ground truth",
            "",
            "No recall for these logs: what they show is how far each track is from the GPS "
            "fixes (which have their own errors) and how confident the localizer was "
            "(the 1-sigma of its position; unknown for smoothed).",
            "",
        ]
        for name, e in no_gt.items():
            lines += [f"### {name}", "", f"{e['frames']} frames, {e['frames_with_gps']} with "
                      "a GPS fix.", "", _no_truth_table(e)]  # fmt: skip
    if rep.get("notes"):
        lines += ["## Notes", ""]
        for name, notes in rep["notes"].items():
            lines += [f"- {name}: {n}" for n in notes]
        lines.append("")
    lines += ["## Plots", ""] + [f"![{p}]({p})" for p in pngs] + [""]
    return "\n".join(lines)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _plots(results: Sequence[ResultLog], out: Path, osm: str | None) -> list[str]:
    maps: dict[tuple[str, tuple[float, float]], OsmMap | None] = {}
    names: list[str] = []
    for r in results:
        src = osm or r.settings.get("osm")
        m = None
        if src:
            key = (str(src), r.origin)
            if key not in maps:
                try:
                    maps[key] = load_map(src, origin=r.origin)
                except RhoTrackError as e:
                    logger.warning("%s; trajectories are drawn without the map", e)
                    maps[key] = None
            m = maps[key]
        tracks = {"truth": r.truth[:, :2], "gps": r.gps_xy}
        tracks.update({k: v[:, :2] for k, v in r.tracks.items() if k != GPS_TRACK})
        img = trajectory_plot(m.canvas if m else None, m.grid if m else None, tracks, r.name)
        fn = f"trajectory_{_safe(r.name)}.png"
        write_png(out / fn, img)
        names.append(fn)
        idx = np.arange(len(r.timestamps_ns), dtype=np.float64)
        if not r.has_truth:
            names.append(_no_truth_plot(r, idx, out))
            continue
        pos, yaw = {}, {}
        for k, v in r.tracks.items():
            err = pose_errors(v, r.truth)
            pos[k] = Series(idx, err["position_m"], COLOURS[k])
            if k != GPS_TRACK:
                yaw[k] = Series(idx, err["yaw_deg"], COLOURS[k])
        img = stack([
            line_chart(pos, f"{r.name}: position error", "frame", "m", (0.0, 20.0)),
            line_chart(yaw, f"{r.name}: yaw error", "frame", "deg", (0.0, 30.0)),
        ])  # fmt: skip
        fn = f"errors_{_safe(r.name)}.png"
        write_png(out / fn, img)
        names.append(fn)
    return names


def _no_truth_plot(r: ResultLog, idx: F64, out: Path) -> str:
    """Offsets to GPS and 1-sigma vs frame, and the distribution of the offsets."""
    off, sig, cdf = {}, {}, {}
    th = np.linspace(0.0, 30.0, 121)
    for k in TRACKS:
        if k not in r.tracks:
            continue
        d = offsets_to_gps(r, k)
        off[k] = Series(idx, d, COLOURS[k])
        if k in r.sigma_m and np.isfinite(r.sigma_m[k]).any():
            sig[k] = Series(idx, r.sigma_m[k], COLOURS[k])
        if np.isfinite(d).any():
            cdf[k] = Series(th, np.array([100 * np.mean(d < t) for t in th]), COLOURS[k])
    charts = [
        line_chart(off, f"{r.name}: offset to the GPS fix (no ground truth)", "frame", "m",
                   (0.0, 30.0)),
        line_chart(sig, f"{r.name}: 1-sigma of the position", "frame", "m", (0.0, 10.0)),
        line_chart(cdf, f"{r.name}: frames with offset to GPS below", "offset (m)", "%",
                   (0, 100)),
    ]  # fmt: skip
    fn = f"gps_offsets_{_safe(r.name)}.png"
    write_png(out / fn, stack(charts))
    return fn


def _recall_plot(results: Sequence[ResultLog], out: Path) -> str:
    curves_p, curves_o = {}, {}
    th = np.linspace(0.0, 10.0, 101)
    for k in REPORT_TRACKS:
        errs = [pose_errors(r.tracks[k], r.truth) for r in results if k in r.tracks]
        if not errs:
            continue
        p = np.concatenate([e["position_m"] for e in errs])
        o = np.concatenate([e["yaw_deg"] for e in errs])
        curves_p[k] = Series(th, np.array([100 * np.mean(p < t) for t in th]), COLOURS[k])
        if k != GPS_TRACK:
            curves_o[k] = Series(th, np.array([100 * np.mean(o < t) for t in th]), COLOURS[k])
    img = side_by_side([
        line_chart(curves_p, "position recall", "threshold (m)", "%", (0, 100), (600, 400)),
        line_chart(curves_o, "orientation recall", "threshold (deg)", "%", (0, 100), (600, 400)),
    ])  # fmt: skip
    write_png(out / "recall.png", img)
    return "recall.png"


def report(
    logs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    osm: str | None = None,
    plots: bool = True,
    topics: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """Write report.json, report.md and the plots of ``logs`` into ``out``; returns the
    report dict. ``osm`` overrides the map recorded by ``localize`` (for the plots)."""
    results = [read_result(p, topics) for p in logs]
    names = [r.name for r in results]
    for r in results:  # unique names
        if names.count(r.name) > 1:
            r.name = f"{r.name}-{r.path.name.removesuffix('.mcap')}"
    rep = build_report(results)
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    pngs = []
    if plots:
        pngs = _plots(results, o, osm)
        with_gt = [r for r in results if r.has_truth]
        if with_gt:
            pngs.append(_recall_plot(with_gt, o))
    atomic_write_text(o / "report.json", json.dumps(rep, indent=2) + "\n")
    atomic_write_text(o / "report.md", _markdown(rep, pngs))
    return rep
