"""``rho-track export``: the tracks of a result log as files other tools read.

- ``tum``: ``timestamp tx ty tz qx qy qz qw`` per line, seconds, ENU metres (z = 0);
  evo_ape tum, the TUM RGB-D tools.
- ``kitti``: the 3 x 4 matrix ``[R | t]`` row-major per line, no timestamps; evo_ape kitti.
- ``csv``: one row per frame and track: time, ENU x / y, heading, WGS84, covariance.
- ``geojson``: a FeatureCollection, one LineString per track (lon, lat; WGS84) with the
  times per coordinate (``coordTimes``); QGIS, geojson.io.
- ``gpx``: GPX 1.1, one ``trk`` per track, a ``trkseg`` per run without gaps.

Tracks: ``per_frame``, ``filtered``, ``smoothed``, ``gps`` (the frame's fix) and
``truth`` (the log's ground truth, when it has one); ``all`` exports every track present.
A frame a track has no pose for is left out of that track. Orientation: the rotation about
z by ``radians(90 - heading)`` (body x forward, ENU); the GPS track has none (identity).
WGS84 through the log's ENU origin (``rho_track.geo.LocalFrame``).

One file holds every exported track for csv, geojson and gpx. TUM and KITTI hold one
trajectory each: with several tracks, ``OUT.tum`` becomes ``OUT_<track>.tum`` per track,
and a KITTI export keeps only the frames every exported track has (so the files line up
row by row, as KITTI tools expect). Files are written atomically.
"""

from __future__ import annotations

import csv
import io
import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rho_track.errors import ConfigError
from rho_track.geo import LocalFrame, yaw_to_enu_angle
from rho_track.io_utils import atomic_write_text
from rho_track.pipeline.keys import GPS_TRACK, REPORT_TRACKS
from rho_track.pipeline.results import ResultLog, read_result

F64 = NDArray[np.float64]
FORMATS = ("tum", "kitti", "csv", "geojson", "gpx")
TRUTH = "truth"
EXPORT_TRACKS: tuple[str, ...] = (*REPORT_TRACKS, TRUTH)
GPX_NS = "http://www.topografix.com/GPX/1/1"


def _poses(r: ResultLog, track: str) -> F64:
    return r.truth if track == TRUTH else r.tracks[track]


def available_tracks(r: ResultLog) -> list[str]:
    """The tracks of ``r`` that have at least one position."""
    have = [k for k in EXPORT_TRACKS if k == TRUTH or k in r.tracks]
    return [k for k in have if np.isfinite(_poses(r, k)[:, :2]).all(axis=1).any()]


def _valid(r: ResultLog, track: str) -> NDArray[np.bool_]:
    p = _poses(r, track)
    ok = np.asarray(np.isfinite(p[:, :2]).all(axis=1), bool)
    return ok if track == GPS_TRACK else ok & np.isfinite(p[:, 2])


def _rotation(yaw_deg: F64, position_only: bool) -> F64:
    """[N x 3 x 3] rotations about z (identity for the position-only GPS track)."""
    th = np.zeros(len(yaw_deg)) if position_only else yaw_to_enu_angle(yaw_deg)
    c, s = np.cos(th), np.sin(th)
    rot = np.zeros((len(th), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return rot


def _iso(t_ns: int) -> str:
    s, ns = divmod(int(t_ns), 1_000_000_000)
    return datetime.fromtimestamp(s, UTC).strftime("%Y-%m-%dT%H:%M:%S") + f".{ns // 1000:06d}Z"


def tum_text(r: ResultLog, track: str) -> str:
    p, ok = _poses(r, track), _valid(r, track)
    half = 0.0 if track == GPS_TRACK else 0.5 * yaw_to_enu_angle(p[ok, 2])
    qz, qw = np.sin(half) * np.ones(ok.sum()), np.cos(half) * np.ones(ok.sum())
    lines = [f"# rho-track {track} of {r.name}: timestamp tx ty tz qx qy qz qw "
             "(s, ENU m about the log's origin)"]  # fmt: skip
    for t, (x, y, _), z, w in zip(r.timestamps_ns[ok], p[ok], qz, qw, strict=True):
        lines.append(f"{t * 1e-9:.9f} {x:.6f} {y:.6f} 0 0 0 {z:.9f} {w:.9f}")
    return "\n".join(lines) + "\n"


def kitti_text(r: ResultLog, track: str, rows: NDArray[np.bool_]) -> str:
    p = _poses(r, track)[rows]
    rot = _rotation(p[:, 2], track == GPS_TRACK)
    out = io.StringIO()
    for rr, (x, y, _) in zip(rot, p, strict=True):
        m = np.column_stack([rr, [x, y, 0.0]]).reshape(12)
        out.write(" ".join(f"{v:.9g}" for v in m) + "\n")
    return out.getvalue()


def csv_text(r: ResultLog, tracks: Sequence[str]) -> str:
    enu = LocalFrame(*r.origin)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["timestamp_s", "track", "x_m", "y_m", "heading_deg", "lat", "lon",
                "cov_ee_m2", "cov_en_m2", "cov_nn_m2"])  # fmt: skip
    for k in tracks:
        p, ok = _poses(r, k), _valid(r, k)
        lat, lon = enu.from_enu(p[ok, 0], p[ok, 1])[:2]
        cov = r.covariance.get(k, np.full((len(p), 2, 2), np.nan))[ok]
        for i, t in enumerate(r.timestamps_ns[ok]):
            x, y, yaw = p[ok][i]
            c = cov[i]
            w.writerow([f"{t * 1e-9:.9f}", k, f"{x:.4f}", f"{y:.4f}",
                        "" if not np.isfinite(yaw) else f"{yaw:.4f}",
                        f"{lat[i]:.9f}", f"{lon[i]:.9f}",
                        *("" if not np.isfinite(v) else f"{v:.6g}"
                          for v in (c[0, 0], c[0, 1], c[1, 1]))])  # fmt: skip
    return out.getvalue()


def geojson_dict(r: ResultLog, tracks: Sequence[str]) -> dict[str, object]:
    """A FeatureCollection: per track a LineString (or a Point for a single frame) in
    WGS84 with, per coordinate, ``coordTimes`` (ISO 8601, as GPX converters write) and
    ``headings_deg``."""
    enu = LocalFrame(*r.origin)
    feats = []
    for k in tracks:
        p, ok = _poses(r, k), _valid(r, k)
        lat, lon = enu.from_enu(p[ok, 0], p[ok, 1])[:2]
        coords = [[round(float(a), 9), round(float(b), 9)] for a, b in zip(lon, lat, strict=True)]
        geom: dict[str, object] = (
            {"type": "LineString", "coordinates": coords} if len(coords) > 1
            else {"type": "Point", "coordinates": coords[0]}
        )  # fmt: skip
        heads = [None if (k == GPS_TRACK or not np.isfinite(v)) else round(float(v), 4)
                 for v in p[ok, 2]]  # fmt: skip
        feats.append({
            "type": "Feature",
            "geometry": geom,
            "properties": {
                "track": k, "log": r.name, "frames": int(ok.sum()),
                "coordTimes": [_iso(t) for t in r.timestamps_ns[ok]],
                "timestamps_ns": [int(t) for t in r.timestamps_ns[ok]],
                "headings_deg": heads,
            },
        })  # fmt: skip
    return {"type": "FeatureCollection", "features": feats,
            "properties": {"origin_lat": r.origin[0], "origin_lon": r.origin[1],
                           "attribution": "map data (c) OpenStreetMap contributors"}}  # fmt: skip


def gpx_text(r: ResultLog, tracks: Sequence[str]) -> str:
    enu = LocalFrame(*r.origin)
    ET.register_namespace("", GPX_NS)
    root = ET.Element(f"{{{GPX_NS}}}gpx", {"version": "1.1", "creator": "rho-track"})
    for k in tracks:
        p, ok = _poses(r, k), _valid(r, k)
        trk = ET.SubElement(root, f"{{{GPX_NS}}}trk")
        ET.SubElement(trk, f"{{{GPX_NS}}}name").text = f"{r.name} {k}"
        seg = None
        for i in range(len(p)):
            if not ok[i]:
                seg = None  # a gap ends the segment
                continue
            if seg is None:
                seg = ET.SubElement(trk, f"{{{GPX_NS}}}trkseg")
            lat, lon = enu.from_enu(p[i, 0], p[i, 1])[:2]
            where = {"lat": f"{float(lat):.9f}", "lon": f"{float(lon):.9f}"}
            pt = ET.SubElement(seg, f"{{{GPX_NS}}}trkpt", where)
            ET.SubElement(pt, f"{{{GPX_NS}}}time").text = _iso(int(r.timestamps_ns[i]))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "unicode") + "\n"


def _per_track_path(out: Path, track: str) -> Path:
    return out.with_name(f"{out.stem}_{track}{out.suffix}")


def export(
    result: str | os.PathLike[str] | ResultLog,
    out: str | os.PathLike[str],
    fmt: str,
    tracks: Sequence[str] = ("smoothed",),
) -> list[Path]:
    """Write ``tracks`` (names of ``EXPORT_TRACKS`` or ``"all"``) of ``result`` as
    ``fmt`` (``FORMATS``) to ``out``; returns the files written."""
    if fmt not in FORMATS:
        raise ConfigError(f"export format {fmt!r} not in {', '.join(FORMATS)}")
    r = result if isinstance(result, ResultLog) else read_result(result)
    have = available_tracks(r)
    names = list(have) if "all" in tracks else list(dict.fromkeys(tracks))
    for k in names:
        if k not in EXPORT_TRACKS:
            raise ConfigError(f"track {k!r} not in {', '.join(EXPORT_TRACKS)} or all")
        if k not in have:
            raise ConfigError(f"{r.path}: no {k} track (the result has {', '.join(have)})")
    o = Path(out)
    if o.is_dir():
        raise ConfigError(f"--out {o} is a folder; give a file name")
    if fmt == "csv":
        return [atomic_write_text(o, csv_text(r, names))]
    if fmt == "geojson":
        return [atomic_write_text(o, json.dumps(geojson_dict(r, names)) + "\n")]
    if fmt == "gpx":
        return [atomic_write_text(o, gpx_text(r, names))]
    paths = [o] if len(names) == 1 else [_per_track_path(o, k) for k in names]
    if fmt == "tum":
        return [atomic_write_text(p, tum_text(r, k)) for p, k in zip(paths, names, strict=True)]
    rows = np.logical_and.reduce([_valid(r, k) for k in names])
    return [atomic_write_text(p, kitti_text(r, k, rows)) for p, k in zip(paths, names, strict=True)]
