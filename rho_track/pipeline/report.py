"""``rho-track report``: metrics and plots of localized logs (docs/ARCHITECTURE.md, Metrics;
Command line and reports).

Reads the MCAP logs ``localize`` wrote (either output format, ``rho_track.pipeline.
results``): per frame the truth, the tracks per_frame / filtered / smoothed with their
position covariance, and ``gps`` (each frame's fix as a position-only track), so a user
sees what the localizer gains over raw GPS (its orientation entries are null). A frame a
track has no pose for counts as a failure in every recall (PR, OR, LatR, LonR) and as
"not localized" in time-to-localize; median errors and ATE are over the frames the track
estimated (``frames_estimated`` says how many). Several logs are aggregated frame by
frame; time-to-localize is the worst over the sequences that localized (-1 if none did),
``never_localized`` names per track the sequences whose error never stays below 5 m, and
``per_sequence`` has each sequence's value.

Next to the recall: ``evo`` (APE and RPE per 10 m and per frame, computed with the evo
library, no alignment unless ``align``; ``rho_track.pipeline.trajectory_metrics``) and
``consistency`` (NEES of each track's covariance: the share of errors inside its 95 %
ellipse and the mean NEES). Logs without ground truth (the normal case for real data) are
described per log instead (``without_ground_truth``): the frames each track estimated,
the distribution of its offsets to the GPS fixes and of its own 1-sigma; ``notes`` carry
what the logs' metadata says a reader must know (origin at the first fix, refused ground
truth, odometry simulated from the ground truth).

Writes into DIR: ``report.json``, ``report.md`` and ``report.html`` (the same tables and
the pictures, self-contained: inline style, pictures embedded, links only to the files
beside it), and PNGs (matplotlib): ``trajectory_<seq>.png`` (truth, GPS, per_frame,
filtered, smoothed over the OSM raster, with the OSM credit), ``errors_<seq>.png``
(position and heading error against time) or, without truth, ``gps_offsets_<seq>.png``,
and ``recall.png`` (recall vs threshold, logs with truth)."""

from __future__ import annotations

import base64
import html
import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rho_track import __version__
from rho_track._logger import logger
from rho_track.errors import RhoTrackError
from rho_track.io_utils import atomic_write_text, writable_folder
from rho_track.metrics import markdown_table, pose_errors, summarize, time_to_localize
from rho_track.osm.map import OsmMap, load_map
from rho_track.pipeline.keys import GPS_TRACK, RECALL_KEYS, REPORT_TRACKS, TRACKS
from rho_track.pipeline.plots import (
    errors_figure,
    offsets_figure,
    recall_figure,
    save_png,
    trajectory_figure,
)
from rho_track.pipeline.results import ResultLog, read_result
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


def build_report(results: Sequence[ResultLog], align: bool = False) -> dict[str, Any]:
    """report.json's content (docs/ARCHITECTURE.md): the recall, evo's APE / RPE and the
    covariance consistency of the logs with ground truth (aggregated frame by frame, and
    ``per_sequence``), ``without_ground_truth`` for the others, ``notes`` (what a reader
    must know, per log), ``counts``, ``timings_s``."""
    with_gt = [r for r in results if r.has_truth]
    no_gt = [r for r in results if not r.has_truth]
    rep: dict[str, Any] = {"sequences": [r.name for r in with_gt], "frames": 0}
    if with_gt:
        rep.update(_recall(with_gt, align))
    else:
        rep["time_to_localize_frames"] = {}
        rep["per_sequence"] = {}
    if no_gt:
        rep["without_ground_truth"] = {r.name: no_truth_summary(r) for r in no_gt}
    rep["notes"] = {r.name: r.notes for r in results if r.notes}
    rep["counts"] = {r.name: r.summary.get("counts", {}) for r in results}
    rep["timings_s"] = {r.name: r.summary.get("timings_s", {}) for r in results}
    return rep


def _recall(with_gt: Sequence[ResultLog], align: bool) -> dict[str, Any]:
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


def consistency_table(cons: dict[str, Any]) -> str:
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


# ---------------------------------------------------------------- documents

# a document is a list of blocks, rendered as Markdown and as HTML from the same content:
# ("h1" | "h2" | "h3" | "p", text), ("table", markdown table), ("ul", [items]), ("img", png)
Block = tuple[str, Any]


def _blocks(rep: dict[str, Any], pngs: list[str]) -> list[Block]:
    b: list[Block] = [("h1", "rho-track report")]
    if rep["sequences"]:
        ttl = rep["time_to_localize_frames"]
        b += [
            ("p", f"Sequences with ground truth: {', '.join(rep['sequences'])} "
                  f"({rep['frames']} frames)."),
            ("p", "Recall in % (error strictly below the threshold; a frame without an "
                  "estimate is a failure); median position error and ATE (RMSE, no "
                  "alignment) in metres. gps: the raw fixes, what the localizer gains over "
                  "them (they have no heading)."),
            ("table", recall_table(rep)),
            ("p", "Time to localize (first frame after which the position error stays "
                  "below 5 m, the worst of the sequences that localized; -1: none did): "
                  + ", ".join(f"{k} {v}" for k, v in ttl.items()) + "."
                  + _never_text(rep.get("never_localized", {}))),
            ("h2", "Trajectory metrics (evo)"),
            ("p", "Absolute (APE) and relative pose errors (RPE between frames 10 m apart "
                  "along the ground truth, and between consecutive frames), computed with "
                  "evo on the SE(2) tracks as SE(3) trajectories, over the frames each "
                  "track estimated; "
                  + ("aligned to the truth (Umeyama, no scale)." if _aligned(rep)
                     else "no alignment (the map fixes the frame).")),
            ("table", evo_table(rep["evo"])),
            ("h2", "Covariance consistency"),
            ("p", "NEES = e^T P^-1 e of the position error e with the track's own "
                  "covariance P (gps: the covariance the fixes state). A consistent "
                  "estimate has 95 % of its errors inside its 95 % ellipse and a mean NEES "
                  "of 2; more means over-confident, less under-confident."),
            ("table", consistency_table(rep["consistency"])),
        ]  # fmt: skip
        if len(rep["per_sequence"]) > 1:
            b.append(("h2", "Per sequence"))
            for name, e in rep["per_sequence"].items():
                rows = {k: e[k] for k in REPORT_TRACKS if k in e}
                b += [("h3", name), ("table", markdown_table(rows, [*KEYS, "ate_m"])),
                      ("table", evo_table(e["evo"]))]  # fmt: skip
    no_gt = rep.get("without_ground_truth", {})
    if no_gt:
        b += [("h2", "Without ground truth"),
              ("p", "No recall for these logs: what they show is how far each track is from "
                    "the GPS fixes (which have their own errors) and how confident the "
                    "localizer was (the 1-sigma of its position).")]  # fmt: skip
        for name, e in no_gt.items():
            b += [("h3", name), ("p", f"{e['frames']} frames, {e['frames_with_gps']} with a "
                                      "GPS fix."), ("table", _no_truth_table(e))]  # fmt: skip
    if rep.get("notes"):
        items = [f"{name}: {n}" for name, notes in rep["notes"].items() for n in notes]
        b += [("h2", "Notes"), ("ul", items)]
    if pngs:
        b.append(("h2", "Plots"))
        b += [("img", p) for p in pngs]
    b.append(("p", f"rho-track {__version__}. Map pictures: {_CREDIT_TEXT}."))
    return b


_CREDIT_TEXT = "map data \u00a9 OpenStreetMap contributors (ODbL)"


def _never_text(never: dict[str, list[str]]) -> str:
    parts = [f"{k}: {', '.join(v)}" for k, v in never.items() if v]
    return (
        (" Never localized (error never stays below 5 m): " + "; ".join(parts) + ".")
        if parts
        else ""
    )


def _aligned(rep: dict[str, Any]) -> bool:
    return any(bool(s and s.get("aligned")) for s in rep.get("evo", {}).values())


def _markdown(blocks: list[Block]) -> str:
    out: list[str] = []
    for kind, v in blocks:
        if kind in ("h1", "h2", "h3"):
            out += ["#" * int(kind[1]) + " " + v, ""]
        elif kind == "p":
            out += [v, ""]
        elif kind == "table":
            out += [v]
        elif kind == "ul":
            out += [f"- {i}" for i in v] + [""]
        elif kind == "img":
            out += [f"![{v}]({v})", ""]
    return "\n".join(out)


def _html_table(md: str) -> str:
    rows = [ln.strip().strip("|").split("|") for ln in md.strip().splitlines()]
    head, body = rows[0], rows[2:]
    th = "".join(f"<th>{html.escape(c.strip())}</th>" for c in head)
    trs = "".join("<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>"
                  for r in body)  # fmt: skip
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


_STYLE = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#222}table{border-collapse:collapse;margin:.6em 0 1.2em}th,td{border:1px solid #ccc;
padding:.25em .6em;text-align:right}td:first-child,th:first-child{text-align:left}
th{background:#f3f3f3}img{max-width:100%;border:1px solid #ddd}figure{margin:1em 0}
figcaption{font-size:.85em;color:#555}"""


def _html(blocks: list[Block], folder: Path) -> str:
    """A self-contained page: inline style, pictures embedded as data URIs (each also
    linked to its file beside the page), links only to files that exist."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>rho-track report</title><style>{_STYLE}</style></head><body>",
    ]
    for kind, v in blocks:
        if kind in ("h1", "h2", "h3"):
            parts.append(f"<{kind}>{html.escape(v)}</{kind}>")
        elif kind == "p":
            parts.append(f"<p>{html.escape(v)}</p>")
        elif kind == "table":
            parts.append(_html_table(v))
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in v) + "</ul>")
        elif kind == "img":
            data = base64.b64encode((folder / v).read_bytes()).decode("ascii")
            name = html.escape(v)
            parts.append(f'<figure><a href="{name}"><img src="data:image/png;base64,{data}" '
                         f'alt="{name}"></a><figcaption>{name}</figcaption></figure>')  # fmt: skip
    links = [n for n in ("report.json", "report.md") if (folder / n).exists()]
    if links:
        parts.append("<p>" + " | ".join(f'<a href="{n}">{n}</a>' for n in links) + "</p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# ---------------------------------------------------------------- plots


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _plots(
    results: Sequence[ResultLog],
    out: Path,
    osm: str | None,
    maps: dict[tuple[str, tuple[float, float]], OsmMap | None],
) -> list[str]:
    """The pictures of ``results``; ``maps`` caches the maps loaded per (map, origin)."""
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
        tracks: dict[str, F64] = {"truth": r.truth, "gps": r.gps_xy}
        tracks.update({k: v for k, v in r.tracks.items() if k != GPS_TRACK})
        fig = trajectory_figure(tracks, r.name, m.canvas if m else None, m.grid if m else None,
                                r.covariance)  # fmt: skip
        fn = f"trajectory_{_safe(r.name)}.png"
        save_png(fig, out / fn, osm_credit=m is not None)
        names.append(fn)
        t = r.seconds
        if not r.has_truth:
            off = {k: offsets_to_gps(r, k) for k in TRACKS if k in r.tracks}
            sig = {k: r.sigma_m(k) for k in REPORT_TRACKS
                   if k in r.tracks and np.isfinite(r.sigma_m(k)).any()}  # fmt: skip
            fn = f"gps_offsets_{_safe(r.name)}.png"
            save_png(offsets_figure(t, off, sig, r.name), out / fn)
            names.append(fn)
            continue
        pos, yaw = {}, {}
        for k in REPORT_TRACKS:
            if k not in r.tracks:
                continue
            err = pose_errors(r.tracks[k], r.truth)
            pos[k] = err["position_m"]
            if k != GPS_TRACK:
                yaw[k] = err["yaw_deg"]
        fn = f"errors_{_safe(r.name)}.png"
        save_png(errors_figure(t, pos, yaw, r.name), out / fn)
        names.append(fn)
    return names


def _recall_plot(results: Sequence[ResultLog], out: Path) -> str:
    curves_p, curves_o = {}, {}
    th = np.linspace(0.0, 10.0, 201)
    for k in REPORT_TRACKS:
        errs = [pose_errors(r.tracks[k], r.truth) for r in results if k in r.tracks]
        if not errs:
            continue
        p = np.concatenate([e["position_m"] for e in errs])
        o = np.concatenate([e["yaw_deg"] for e in errs])
        curves_p[k] = np.array([100 * np.mean(p < t) for t in th])
        if k != GPS_TRACK:
            curves_o[k] = np.array([100 * np.mean(o < t) for t in th])
    save_png(recall_figure(curves_p, curves_o, th, th), out / "recall.png")
    return "recall.png"


def report(
    logs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    osm: str | None = None,
    plots: bool = True,
    topics: Mapping[str, str] | None = None,
    align: bool = False,
) -> dict[str, Any]:
    """Write report.json, report.md, report.html and the plots of ``logs`` into ``out``;
    returns the report dict. ``osm`` overrides the map recorded by ``localize`` (for the
    plots); ``align``: evo's metrics after an SE(3) alignment to the truth."""
    results = [read_result(p, topics) for p in logs]
    maps: dict[tuple[str, tuple[float, float]], OsmMap | None] = {}
    if osm is not None and plots:  # a map the user names must load (a recorded one may be gone)
        maps[(str(osm), results[0].origin)] = load_map(osm, origin=results[0].origin)
    o = writable_folder(out)  # before the pictures: a read-only folder fails here
    names = [r.name for r in results]
    for r in results:  # unique names
        if names.count(r.name) > 1:
            r.name = f"{r.name}-{r.path.name.removesuffix('.mcap')}"
    rep = build_report(results, align)
    pngs = []
    if plots:
        pngs = _plots(results, o, osm, maps)
        with_gt = [r for r in results if r.has_truth]
        if with_gt:
            pngs.append(_recall_plot(with_gt, o))
    blocks = _blocks(rep, pngs)
    atomic_write_text(o / "report.json", json.dumps(rep, indent=2) + "\n")
    atomic_write_text(o / "report.md", _markdown(blocks))
    atomic_write_text(o / "report.html", _html(blocks, o))
    return rep


__all__ = ["build_report", "read_result", "recall_table", "report", "track_summary"]
