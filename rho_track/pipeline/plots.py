"""The pictures of ``rho-track report``, drawn with matplotlib (object API and the Agg
canvas: no pyplot state, no display needed).

- ``trajectory_figure``: tracks over the colourized OSM raster (north up, ENU metres),
  start and end markers, heading ticks and 95 % uncertainty ellipses every few frames,
  the OpenStreetMap credit the licence requires;
- ``errors_figure``: position and heading error against time (s), values beyond the
  plotted range drawn on its top edge as triangles and counted in the legend;
- ``offsets_figure`` (logs without ground truth), ``recall_figure`` (recall vs threshold).
Every figure is written with ``save_png`` (atomically). ``report_pictures`` and
``recall_picture`` draw and write them for localized logs (rho_track.pipeline.results):
``trajectory_<seq>.png``, ``errors_<seq>.png`` or, without truth, ``gps_offsets_<seq>.png``,
and ``recall.png``.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from numpy.typing import NDArray

from rho_track._logger import logger
from rho_track.errors import RhoTrackError
from rho_track.geo import yaw_to_enu_angle
from rho_track.io_utils import atomic_write_bytes
from rho_track.metrics import pose_errors
from rho_track.osm.map import OsmMap, load_map
from rho_track.osm.raster import RasterGrid
from rho_track.osm.render import OSM_CREDIT, colourize
from rho_track.pipeline.keys import GPS_TRACK, REPORT_TRACKS, TRACKS
from rho_track.pipeline.report_metrics import offsets_to_gps
from rho_track.pipeline.results import ResultLog

F64 = NDArray[np.float64]
COLOURS: dict[str, str] = {
    "truth": "#000000",
    "gps": "#969696",
    "per_frame": "#dc2828",
    "filtered": "#1e5ae6",
    "smoothed": "#00a03c",
}
_STYLE = {  # track -> (linestyle, marker, linewidth, marker size, z order)
    "truth": ("-", "", 2.5, 0, 3),
    "gps": ("", ".", 0, 3, 1),
    "per_frame": ("", ".", 0, 3, 2),
    "filtered": ("-", "", 1.4, 0, 4),
    "smoothed": ("-", "", 1.4, 0, 5),
}
CHI2_2DOF_95 = 5.991464547107979


def save_png(
    fig: Figure, path: str | os.PathLike[str], osm_credit: bool = False, dpi: int = 110
) -> Path:
    """Render ``fig`` to PNG bytes and write them atomically; ``osm_credit`` (a picture of
    OSM data) also puts the credit in the PNG's Copyright text chunk."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    meta = {"Software": "rho-track", **({"Copyright": OSM_CREDIT} if osm_credit else {})}
    fig.savefig(buf, format="png", dpi=dpi, metadata=meta)
    return atomic_write_bytes(path, buf.getvalue())


def _credit(ax: Axes) -> None:
    ax.text(0.995, 0.005, OSM_CREDIT, transform=ax.transAxes, ha="right", va="bottom",
            fontsize=7, color="#333333",
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1.5})  # fmt: skip


def _runs(ok: NDArray[np.bool_]) -> list[NDArray[np.int64]]:
    """Index runs of consecutive True values."""
    idx = np.flatnonzero(ok)
    if not len(idx):
        return []
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)


def ellipse_95(xy: F64, cov: F64, colour: str) -> Ellipse:
    """The 95 % confidence ellipse of a 2-D Gaussian (``cov`` [2 x 2], m^2) at ``xy``."""
    vals, vecs = np.linalg.eigh(np.asarray(cov, np.float64))
    vals = np.maximum(vals, 0.0)
    angle = float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))
    w, h = 2.0 * np.sqrt(CHI2_2DOF_95 * vals[1]), 2.0 * np.sqrt(CHI2_2DOF_95 * vals[0])
    return Ellipse((float(xy[0]), float(xy[1])), w, h, angle=angle, fill=False,
                   edgecolor=colour, linewidth=0.8, alpha=0.8)  # fmt: skip


def _map_background(ax: Axes, canvas: NDArray[np.uint8], grid: RasterGrid,
                    lo: F64, hi: F64) -> None:  # fmt: skip
    """The raster crop covering [lo, hi] (ENU m), faded, north up."""
    r = grid.resolution
    uv0 = np.floor(grid.world_to_pixel((lo[0], hi[1]))).astype(int)
    uv1 = np.ceil(grid.world_to_pixel((hi[0], lo[1]))).astype(int) + 1
    crop = np.zeros((3, uv1[1] - uv0[1], uv1[0] - uv0[0]), np.uint8)
    su0, sv0 = max(uv0[0], 0), max(uv0[1], 0)
    su1, sv1 = min(uv1[0], grid.width), min(uv1[1], grid.height)
    if su1 > su0 and sv1 > sv0:
        crop[:, sv0 - uv0[1] : sv1 - uv0[1], su0 - uv0[0] : su1 - uv0[0]] = canvas[
            :, sv0:sv1, su0:su1
        ]
    rgb = (0.55 * colourize(crop, node_radius=0) + 0.45 * 255).astype(np.uint8)
    # pixel (u, v) is centred at (x0 + u r, y0 - v r): the crop's outer edges
    left = grid.x0 + (uv0[0] - 0.5) * r
    top = grid.y0 - (uv0[1] - 0.5) * r
    extent = (left, left + rgb.shape[1] * r, top - rgb.shape[0] * r, top)
    ax.imshow(rgb, extent=extent, interpolation="nearest", origin="upper", zorder=0)


def trajectory_figure(
    tracks: Mapping[str, F64],
    title: str,
    canvas: NDArray[np.uint8] | None = None,
    grid: RasterGrid | None = None,
    covariances: Mapping[str, F64] | None = None,
    every: int = 10,
    margin_m: float = 25.0,
    searching: NDArray[np.bool_] | None = None,
) -> Figure:
    """Tracks ``name -> [N x 3] (x_m, y_m, yaw_deg)`` or ``[N x 2]`` (names of
    ``COLOURS``; NaN rows are gaps) over the map raster ``canvas [3, H, W]`` on ``grid``
    (None: no map). Every ``every`` frames: a heading tick on tracks with headings and the
    95 % ellipse of ``covariances[name]`` ``[N x 2 x 2]``. The view covers the truth and
    the estimates; GPS fixes far outside it are left out. ``searching [N]``: the frames
    of the whole-map search, whose filtered estimate (the belief's mean, no place of the
    camera) is drawn apart, grey and dotted, without ellipses."""
    fig = Figure(figsize=(8.0, 7.6), layout="constrained")
    ax = fig.add_subplot()
    if searching is not None and searching.any() and "filtered" in tracks:
        tracks = dict(tracks)
        f = np.array(tracks["filtered"], np.float64)
        mean = np.where(searching[:, None], f, np.nan)
        tracks["filtered"] = np.where(searching[:, None], np.nan, f)
        ax.plot(mean[:, 0], mean[:, 1], linestyle=":", color="#7a7a7a", linewidth=1.2,
                label="filtered while searching (the belief's mean)")  # fmt: skip
    # the view: the truth and the estimates (not the GPS, not the searching belief's mean)
    main = [np.asarray(v)[:, :2] for k, v in tracks.items() if k != "gps" and len(v)]
    allp = np.concatenate(main or [np.asarray(v)[:, :2] for v in tracks.values()])
    allp = allp[np.isfinite(allp).all(axis=1)]
    if not len(allp):
        allp = np.zeros((1, 2))
    lo, hi = allp.min(0) - margin_m, allp.max(0) + margin_m
    span = float(max(hi - lo))
    mid = 0.5 * (lo + hi)
    lo, hi = mid - 0.5 * span, mid + 0.5 * span  # square view
    if canvas is not None and grid is not None:
        _map_background(ax, canvas, grid, lo, hi)
    tick = 0.04 * span
    for name in ("gps", "truth", "per_frame", "filtered", "smoothed"):
        if name not in tracks or not len(tracks[name]):
            continue
        p = np.asarray(tracks[name], np.float64)
        col = COLOURS[name]
        ls, mk, lw, ms, z = _STYLE[name]
        ok = np.asarray(np.isfinite(p[:, :2]).all(axis=1), bool)
        label = name
        for i, run in enumerate(_runs(ok)):
            ax.plot(p[run, 0], p[run, 1], linestyle=ls or "none", marker=mk or None,
                    linewidth=lw, markersize=ms, color=col, zorder=z,
                    label=label if i == 0 else None)  # fmt: skip
        if not ok.any():
            continue
        first, last = np.flatnonzero(ok)[[0, -1]]
        if name != "gps":
            ax.plot(*p[first, :2], marker="o", markersize=7, markerfacecolor="white",
                    markeredgecolor=col, markeredgewidth=1.8, zorder=z + 1)  # fmt: skip
            ax.plot(*p[last, :2], marker="s", markersize=7, markerfacecolor=col,
                    markeredgecolor="white", zorder=z + 1)  # fmt: skip
        sel = np.flatnonzero(ok)[::every]
        if p.shape[1] > 2 and name != "gps":
            th = yaw_to_enu_angle(p[sel, 2])
            good = np.isfinite(th)
            q = p[sel][good]
            # arrows of length `tick` (m) along the heading, beside the line they sit on
            ax.quiver(q[:, 0], q[:, 1], np.cos(th[good]), np.sin(th[good]), color=col,
                      angles="xy", scale_units="xy", scale=1.0 / tick, width=0.004,
                      headwidth=3.5, headlength=4.0, zorder=z + 1)  # fmt: skip
        cov = (covariances or {}).get(name)
        if cov is not None and name in ("filtered", "smoothed"):
            for i in sel:
                if np.isfinite(cov[i]).all():
                    ax.add_patch(ellipse_95(p[i, :2], cov[i], col))
    ax.plot([], [], marker="o", linestyle="none", markerfacecolor="white",
            markeredgecolor="black", label="start")  # fmt: skip
    ax.plot([], [], marker="s", linestyle="none", color="black", label="end")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{title}\nheading ticks and 95 % ellipses every {every} frames", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    if canvas is not None:
        _credit(ax)
    return fig


def _shade_searching(ax: Axes, t_s: F64, searching: NDArray[np.bool_] | None) -> None:
    """Shade the time spans of the whole-map search (frames ``searching``)."""
    for i, run in enumerate(_runs(searching if searching is not None else np.zeros(0, bool))):
        hi = t_s[min(run[-1] + 1, len(t_s) - 1)]
        ax.axvspan(t_s[run[0]], hi, color="#d9d9d9", zorder=0,
                   label="searching (not localized)" if i == 0 else None)  # fmt: skip


def _clipped_lines(ax: Axes, x: F64, y: F64, colour: str, label: str, ymax: float,
                   dots: bool = False) -> None:  # fmt: skip
    """``y`` against ``x`` on [0, ymax]: values above it on the top edge as triangles,
    their count in the legend label."""
    over = np.isfinite(y) & (y > ymax)
    if over.any():
        label = f"{label} ({int(over.sum())} above {ymax:g}, max {np.nanmax(y):.3g})"
    yc = np.where(over, ymax, y)
    style = {"linestyle": "none", "marker": ".", "markersize": 3} if dots else {"linewidth": 1.2}
    ax.plot(x, yc, color=colour, label=label, **style)
    if over.any():
        ax.plot(x[over], np.full(over.sum(), ymax), linestyle="none", marker="^",
                markersize=5, color=colour, clip_on=False)  # fmt: skip


def errors_figure(
    t_s: F64,
    position_m: Mapping[str, F64],
    yaw_deg: Mapping[str, F64],
    title: str,
    limits: tuple[float, float] = (20.0, 30.0),
    searching: NDArray[np.bool_] | None = None,
) -> Figure:
    """Position and heading error against time since the first frame; ``searching [N]``:
    the frames of the whole-map search, shaded."""
    fig = Figure(figsize=(9.0, 6.4), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    panels = ((axes[0], position_m, limits[0], "position error", "m"),
              (axes[1], yaw_deg, limits[1], "heading error", "deg"))  # fmt: skip
    for ax, errs, lim, what, unit in panels:
        _shade_searching(ax, t_s, searching)
        for k, e in errs.items():
            _clipped_lines(ax, t_s, e, COLOURS[k], k, lim, dots=k in ("gps", "per_frame"))
        ax.set_ylim(0.0, lim)
        ax.set_ylabel(f"{what} ({unit})")
        ax.grid(True, color="#e0e0e0")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    axes[1].set_xlabel("time since the first frame (s)")
    fig.suptitle(f"{title}: errors against the ground truth\n(range clipped: triangles on "
                 "the top edge mark values above it)", fontsize=10)  # fmt: skip
    return fig


def offsets_figure(
    t_s: F64, offsets_m: Mapping[str, F64], sigmas_m: Mapping[str, F64], title: str,
    limit_m: float = 30.0, searching: NDArray[np.bool_] | None = None,
) -> Figure:  # fmt: skip
    """Without ground truth: each track's offset to the frame's GPS fix and its own
    1-sigma against time (the search's frames shaded), and the distribution of the
    offsets."""
    fig = Figure(figsize=(9.0, 9.0), layout="constrained")
    ax0, ax1, ax2 = fig.subplots(3, 1)
    _shade_searching(ax0, t_s, searching)
    _shade_searching(ax1, t_s, searching)
    for k, d in offsets_m.items():
        _clipped_lines(ax0, t_s, d, COLOURS[k], k, limit_m, dots=k == "per_frame")
    for k, s in sigmas_m.items():
        _clipped_lines(ax1, t_s, s, COLOURS[k], k, 10.0)
    th = np.linspace(0.0, limit_m, 241)
    for k, d in offsets_m.items():
        d = d[np.isfinite(d)]
        if len(d):
            ax2.plot(th, [100.0 * np.mean(d < v) for v in th], color=COLOURS[k], label=k)
    ax0.set(ylim=(0, limit_m), ylabel="offset to GPS (m)", xlabel="time since the first frame (s)",
            title=f"{title}: no ground truth; offset of each track to the GPS fix")  # fmt: skip
    ax1.set(ylim=(0, 10.0), ylabel="1-sigma (m)", xlabel="time since the first frame (s)",
            title="the track's own position 1-sigma")  # fmt: skip
    ax2.set(ylim=(0, 100), xlim=(0, limit_m), xlabel="offset to GPS (m)", ylabel="% of frames",
            title="frames with an offset below")  # fmt: skip
    for ax in (ax0, ax1, ax2):
        ax.grid(True, color="#e0e0e0")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def recall_figure(position: Mapping[str, F64], yaw: Mapping[str, F64], th_m: F64,
                  th_deg: F64) -> Figure:  # fmt: skip
    """Recall (%) against the threshold: position (m) and heading (deg)."""
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    ax0, ax1 = fig.subplots(1, 2)
    for k, c in position.items():
        ax0.plot(th_m, c, color=COLOURS[k], label=k)
    for k, c in yaw.items():
        ax1.plot(th_deg, c, color=COLOURS[k], label=k)
    ax0.set(xlabel="position threshold (m)", ylabel="recall (%)", ylim=(0, 100),
            xlim=(0, th_m[-1]), title="position recall")  # fmt: skip
    ax1.set(xlabel="heading threshold (deg)", ylabel="recall (%)", ylim=(0, 100),
            xlim=(0, th_deg[-1]), title="heading recall")  # fmt: skip
    for ax in (ax0, ax1):
        ax.grid(True, color="#e0e0e0")
        ax.legend(loc="lower right", fontsize=8)
    return fig


# ---------------------------------------------------------------- pictures of localized logs


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def report_pictures(
    results: Sequence[ResultLog],
    out: Path,
    osm: str | None,
    maps: dict[tuple[str, tuple[float, float]], OsmMap | None],
) -> list[str]:
    """Write the pictures of ``results`` into ``out``, each trajectory over the map
    ``osm`` (None: the one ``localize`` recorded; one that does not load: no map, with a
    warning); ``maps`` caches the maps loaded per (map, origin). Returns the file names."""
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
        states = np.array([st == "searching" for st in r.states], bool)
        searching = states if len(states) == len(r.truth) else None  # None: no /rho/state
        fig = trajectory_figure(tracks, r.name, m.canvas if m else None, m.grid if m else None,
                                r.covariance, searching=searching)  # fmt: skip
        fn = f"trajectory_{_safe(r.name)}.png"
        save_png(fig, out / fn, osm_credit=m is not None)
        names.append(fn)
        t = r.seconds
        if not r.has_truth:
            off = {k: offsets_to_gps(r, k) for k in TRACKS if k in r.tracks}
            sig = {k: r.sigma_m(k) for k in REPORT_TRACKS
                   if k in r.tracks and np.isfinite(r.sigma_m(k)).any()}  # fmt: skip
            fn = f"gps_offsets_{_safe(r.name)}.png"
            save_png(offsets_figure(t, off, sig, r.name, searching=searching), out / fn)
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
        save_png(errors_figure(t, pos, yaw, r.name, searching=searching), out / fn)
        names.append(fn)
    return names


def recall_picture(results: Sequence[ResultLog], out: Path) -> str:
    """Write recall.png (recall vs threshold over ``results``, logs with ground truth)
    into ``out``; returns its name."""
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
