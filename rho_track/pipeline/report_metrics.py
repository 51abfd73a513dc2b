"""The numbers and tables of ``rho-track report`` (what they mean: rho_track.pipeline.report):
for logs with ground truth, per track the recall row (rho_track.metrics), time-to-localize,
evo's APE / RPE and the covariance consistency (rho_track.pipeline.trajectory_metrics),
aggregated frame by frame and per sequence; for logs without it, the offsets to the GPS
fixes and the tracks' own 1-sigma; and the Markdown table of each."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rho_track.metrics import markdown_table, pose_errors, summarize, time_to_localize
from rho_track.pipeline.keys import GPS_TRACK, RECALL_KEYS, REPORT_TRACKS, TRACKS
from rho_track.pipeline.results import ResultLog
from rho_track.pipeline.trajectory_metrics import (
    TrackErrors,
    consistency,
    join,
    nees,
    track_errors,
)

F64 = NDArray[np.float64]
KEYS = list(RECALL_KEYS)
_EVO_COLUMNS = {  # report.md column -> (metric, statistic)
    "APE rmse (m)": ("ape_translation_m", "rmse"),
    "APE median (m)": ("ape_translation_m", "median"),
    "APE rmse (deg)": ("ape_rotation_deg", "rmse"),
    "RPE 10 m rmse (m)": ("rpe_10m_translation_m", "rmse"),
    "RPE 10 m rmse (deg)": ("rpe_10m_rotation_deg", "rmse"),
    "RPE frame rmse (m)": ("rpe_frame_translation_m", "rmse"),
    "RPE frame rmse (deg)": ("rpe_frame_rotation_deg", "rmse"),
}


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
        sig = r.sigma_m(k)[ok]
        out[k] = {
            "frames_estimated": int(ok.sum()),
            "offset_to_gps_m": _stats(d[np.isfinite(d)]),
            "sigma_m": _stats(sig[np.isfinite(sig)]),
        }
    return out


def truth_metrics(with_gt: Sequence[ResultLog], align: bool) -> dict[str, Any]:
    """The part of report.json about the logs with ground truth: per track the recall row,
    time-to-localize (the worst over the logs it localized, -1 if none; ``never_localized``
    names the others), evo's statistics and the covariance consistency, aggregated over
    ``with_gt`` frame by frame, and each log's values in ``per_sequence``."""
    tracks = [k for k in REPORT_TRACKS if any(k in r.tracks for r in with_gt)]
    nan = np.full(3, np.nan)
    rep: dict[str, Any] = {}
    per_seq: dict[str, Any] = {}
    gts, ests = [], {k: [] for k in tracks}  # type: ignore[var-annotated]
    evo_parts: dict[str, list[TrackErrors]] = {k: [] for k in tracks}
    nees_parts: dict[str, list[F64]] = {k: [] for k in tracks}
    for r in with_gt:
        ok = np.isfinite(r.truth).all(axis=1)
        gt = r.truth[ok]
        gts.append(gt)
        entry: dict[str, Any] = {"frames": int(ok.sum()), "time_to_localize_frames": {},
                                 "evo": {}, "consistency": {}}  # fmt: skip
        for k in tracks:
            est_all = r.tracks.get(k, np.tile(nan, (len(r.truth), 1)))
            est = est_all[ok]
            ests[k].append(est)
            entry[k] = track_summary(est, gt, k == GPS_TRACK)
            entry["time_to_localize_frames"][k] = _ttl(est, gt)
            te = track_errors(est_all, r.truth, r.timestamps_ns, align, k == GPS_TRACK)
            evo_parts[k].append(te)
            entry["evo"][k] = te.statistics()
            cov = r.covariance.get(k)
            if cov is not None:
                v = nees(est_all[:, :2], r.truth[:, :2], cov)
                nees_parts[k].append(v)
                entry["consistency"][k] = consistency(v)
        per_seq[r.name] = entry
    gt_all = np.concatenate(gts)
    rep["frames"] = len(gt_all)
    for k in tracks:
        rep[k] = track_summary(np.concatenate(ests[k]), gt_all, k == GPS_TRACK)
    ttl, never = {}, {}
    for k in tracks:
        vals = {n: e["time_to_localize_frames"][k] for n, e in per_seq.items()}
        done = [v for v in vals.values() if v >= 0]
        ttl[k] = max(done) if done else -1  # the worst of the logs it localized
        never[k] = [n for n, v in vals.items() if v < 0]
    rep["time_to_localize_frames"] = ttl
    rep["never_localized"] = never
    rep["evo"] = {k: join(evo_parts[k]).statistics() for k in tracks}
    rep["consistency"] = {
        k: consistency(np.concatenate(nees_parts[k])) if nees_parts[k] else None for k in tracks
    }
    rep["per_sequence"] = per_seq
    return rep


# ---------------------------------------------------------------- tables


def recall_table(rep: dict[str, Any]) -> str:
    """The Markdown recall table (one row per track) with median error and ATE."""
    rows = {k: rep[k] for k in REPORT_TRACKS if k in rep}
    return markdown_table(rows, [*KEYS, "median_position_error_m", "ate_m"])


def evo_table(evo: dict[str, Any]) -> str:
    """The Markdown table of evo's APE and RPE (rmse, median) per track; "-" where a
    metric does not apply (GPS headings) or has no pair."""
    cols = list(_EVO_COLUMNS)
    lines = ["| | frames | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for k in REPORT_TRACKS:
        s = evo.get(k)
        if s is None:
            continue
        cells = []
        for metric, stat in _EVO_COLUMNS.values():
            v = s.get(metric)
            cells.append("-" if v is None else f"{v[stat]:.2f}")
        lines.append(f"| {k} | {s['frames']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def odometry_scale_table(scales: dict[str, dict[str, float]]) -> str:
    """The Markdown table of each log's odometry scale factor: the filter's final estimate
    and the smoother's (the result summary's ``estimates``)."""
    lines = ["| log | filter | smoother |", "|---|---|---|"]
    for name, e in scales.items():
        cells = [f"{e[k]:.4f}" if k in e else "-"
                 for k in ("odometry_scale", "smoothed_odometry_scale")]  # fmt: skip
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def consistency_table(cons: dict[str, Any]) -> str:
    """The Markdown table of the covariance consistency (NEES) per track."""
    lines = [
        "| | frames with a covariance | inside the 95 % ellipse (%) | mean NEES | median NEES |",
        "|---|---|---|---|---|",
    ]
    for k in REPORT_TRACKS:
        c = cons.get(k)
        if c is None:
            if k in cons:
                lines.append(f"| {k} | 0 | - | - | - |")
            continue
        lines.append(f"| {k} | {c['frames']} | {c['inside_95_ellipse_percent']:.1f} | "
                     f"{c['mean_nees']:.2f} | {c['median_nees']:.2f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def no_truth_table(e: dict[str, Any]) -> str:
    """The Markdown table of a log without ground truth (``no_truth_summary``): per track
    the frames estimated, the offsets to GPS and the 1-sigma (median / p90)."""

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


FALSE_LOCK_M = 10.0  # a frame reported localized this far off is a false lock
LOCK_KEYS = ["frames", "frames_searching", "frames_localized", "time_to_localize_frames",
             "false_lock_frames", "PR@5m_localized"]  # fmt: skip


def lock_summary(r: ResultLog) -> dict[str, Any] | None:
    """The global search's record of a log (its ``/rho/state`` per frame), or None when
    the log has none: frames searching and localized, the first localized frame, and with
    ground truth the *false locks* (frames reported localized more than ``FALSE_LOCK_M``
    off) and the filtered track's PR@5m over the localized frames."""
    st = np.array(r.states, dtype=object)
    loc, searching = st == "localized", st == "searching"
    if not searching.any():
        return None
    out: dict[str, Any] = {
        "frames": len(st),
        "frames_searching": int(searching.sum()),
        "frames_localized": int(loc.sum()),
        "time_to_localize_frames": int(np.argmax(loc)) if loc.any() else -1,
    }
    f = r.tracks.get("filtered")
    if r.has_truth and f is not None:
        err = np.hypot(*(f[:, :2] - r.truth[:, :2]).T)
        err = np.where(np.isfinite(err), err, np.inf)
        out["false_lock_frames"] = int((loc & (err > FALSE_LOCK_M)).sum())
        if loc.any():
            out["PR@5m_localized"] = round(100.0 * float(np.mean(err[loc] < 5.0)), 2)
    return out


def lock_table(rows: dict[str, dict[str, Any]]) -> str:
    return markdown_table(rows, LOCK_KEYS)
