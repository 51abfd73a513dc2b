"""``rho-track report``: metrics and plots of localized logs (docs/ARCHITECTURE.md, Metrics;
Command line and reports). This module builds the report and writes it: the numbers and
tables are in rho_track.pipeline.report_metrics, the documents in
rho_track.pipeline.report_render, the pictures in rho_track.pipeline.plots.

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
truth, odometry simulated from the ground truth); ``odometry_scale`` the factor by which
the filter and the smoother found each log's odometry to err.

Writes into DIR: ``report.json``, ``report.md`` and ``report.html`` (the same tables and
the pictures, self-contained: inline style, pictures embedded, links only to the files
beside it), and PNGs (matplotlib): ``trajectory_<seq>.png`` (truth, GPS, per_frame,
filtered, smoothed over the OSM raster, with the OSM credit), ``errors_<seq>.png``
(position and heading error against time) or, without truth, ``gps_offsets_<seq>.png``,
and ``recall.png`` (recall vs threshold, logs with truth)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

from rho_track.io_utils import atomic_write_text, writable_folder
from rho_track.osm.map import OsmMap, load_map
from rho_track.pipeline.plots import recall_picture, report_pictures
from rho_track.pipeline.report_metrics import (
    lock_summary,
    no_truth_summary,
    recall_table,
    track_summary,
    truth_metrics,
)
from rho_track.pipeline.report_render import report_blocks, to_html, to_markdown
from rho_track.pipeline.results import ResultLog, read_result


def build_report(results: Sequence[ResultLog], align: bool = False) -> dict[str, Any]:
    """report.json's content (docs/ARCHITECTURE.md): the recall, evo's APE / RPE and the
    covariance consistency of the logs with ground truth (aggregated frame by frame, and
    ``per_sequence``), ``without_ground_truth`` for the others, ``notes`` (what a reader
    must know, per log), ``odometry_scale`` (per log with odometry the filter's and the
    smoother's estimate of its scale factor), ``counts``, ``timings_s``."""
    with_gt = [r for r in results if r.has_truth]
    no_gt = [r for r in results if not r.has_truth]
    rep: dict[str, Any] = {"sequences": [r.name for r in with_gt], "frames": 0}
    if with_gt:
        rep.update(truth_metrics(with_gt, align))
    else:
        rep["time_to_localize_frames"] = {}
        rep["per_sequence"] = {}
    if no_gt:
        rep["without_ground_truth"] = {r.name: no_truth_summary(r) for r in no_gt}
    locks = {r.name: lock_summary(r) for r in results}
    if any(v is not None for v in locks.values()):
        rep["global_search"] = {k: v for k, v in locks.items() if v is not None}
    rep["notes"] = {r.name: r.notes for r in results if r.notes}
    scales = {r.name: r.summary["estimates"] for r in results if r.summary.get("estimates")}
    if scales:
        rep["odometry_scale"] = scales
    rep["counts"] = {r.name: r.summary.get("counts", {}) for r in results}
    rep["timings_s"] = {r.name: r.summary.get("timings_s", {}) for r in results}
    return rep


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
        pngs = report_pictures(results, o, osm, maps)
        with_gt = [r for r in results if r.has_truth]
        if with_gt:
            pngs.append(recall_picture(with_gt, o))
    blocks = report_blocks(rep, pngs)
    atomic_write_text(o / "report.json", json.dumps(rep, indent=2) + "\n")
    atomic_write_text(o / "report.md", to_markdown(blocks))
    atomic_write_text(o / "report.html", to_html(blocks, o))
    return rep


__all__ = ["build_report", "read_result", "recall_table", "report", "track_summary"]
