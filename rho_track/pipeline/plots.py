"""Plots of ``rho-track report``, drawn with OpenCV (no plotting library needed).

- ``trajectory_plot``: tracks over the colourized OSM raster (north up), with a legend
  and a scale bar;
- ``line_chart``: series on linear axes with ticks, grid and a legend (errors vs frame,
  recall vs threshold).
Images are RGB ``[H, W, 3]`` uint8; ``rho_track.osm.render.write_png`` writes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.osm.raster import RasterGrid
from rho_track.osm.render import colourize

Image = NDArray[np.uint8]
F64 = NDArray[np.float64]
FONT = cv2.FONT_HERSHEY_SIMPLEX
# RGB colours of the tracks
COLOURS: dict[str, tuple[int, int, int]] = {
    "truth": (0, 0, 0),
    "gps": (150, 150, 150),
    "per_frame": (220, 40, 40),
    "filtered": (30, 90, 230),
    "smoothed": (0, 160, 60),
}


@dataclass(frozen=True)
class Series:
    x: F64
    y: F64
    colour: tuple[int, int, int]
    style: str = "line"  # line | dots


def _text(img: Image, s: str, org: tuple[int, int], scale: float = 0.5, colour=(0, 0, 0)) -> None:
    cv2.putText(img, s, org, FONT, scale, colour, 1, cv2.LINE_AA)


def _legend(img: Image, items: list[tuple[str, tuple[int, int, int], str]], x: int, y: int) -> None:
    w = 14 + max(cv2.getTextSize(n, FONT, 0.5, 1)[0][0] for n, _, _ in items) + 36
    h = 10 + 20 * len(items)
    sub = img[y : y + h, x : x + w]
    sub[:] = (0.25 * sub + 0.75 * 255).astype(np.uint8)
    cv2.rectangle(img, (x, y), (x + w, y + h), (90, 90, 90), 1)
    for i, (name, col, style) in enumerate(items):
        yy = y + 16 + 20 * i
        if style == "dots":
            for dx in (8, 16, 24):
                cv2.circle(img, (x + dx, yy - 4), 2, col, -1, cv2.LINE_AA)
        else:
            cv2.line(img, (x + 6, yy - 4), (x + 28, yy - 4), col, 3, cv2.LINE_AA)
        _text(img, name, (x + 36, yy))


def _polyline(
    img: NDArray[np.uint8], pts: F64, col: tuple[int, int, int], style: str, width: int
) -> None:
    ok = np.all(np.isfinite(pts), axis=1)
    if style == "dots":
        for p in np.round(pts[ok]).astype(int):
            cv2.circle(img, (int(p[0]), int(p[1])), width, col, -1, cv2.LINE_AA)
        return
    # break the line where points are missing
    runs = np.split(np.arange(len(pts)), np.nonzero(~ok)[0])
    for r in runs:
        r = r[ok[r]]
        if len(r) >= 2:
            q = np.round(pts[r] * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [q], False, col, width, cv2.LINE_AA, shift=4)


def trajectory_plot(
    canvas: NDArray[np.uint8] | None,
    grid: RasterGrid | None,
    tracks: Mapping[str, F64],
    title: str,
    margin_m: float = 25.0,
    max_side_px: int = 1000,
) -> Image:
    """Tracks ``name -> [N x 2] (x_m, y_m)`` (names of ``COLOURS``) over the map raster
    ``canvas [3, H, W]`` on ``grid`` (None: a white background). The view covers the
    truth and the estimates; GPS fixes far outside it are left out."""
    main = [v for k, v in tracks.items() if k != "gps" and len(v)]
    allp = np.concatenate(main or list(tracks.values()))
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi = allp.min(0) - margin_m, allp.max(0) + margin_m
    span = float(max(hi - lo))
    scale = max_side_px / span  # px per metre
    w = int(np.ceil((hi[0] - lo[0]) * scale))
    h = int(np.ceil((hi[1] - lo[1]) * scale))
    if canvas is not None and grid is not None:
        uv0 = np.floor(grid.world_to_pixel((lo[0], hi[1]))).astype(int)
        uv1 = np.ceil(grid.world_to_pixel((hi[0], lo[1]))).astype(int) + 1
        crop = np.zeros((3, uv1[1] - uv0[1], uv1[0] - uv0[0]), np.uint8)
        su0, sv0 = max(uv0[0], 0), max(uv0[1], 0)
        su1, sv1 = min(uv1[0], grid.width), min(uv1[1], grid.height)
        if su1 > su0 and sv1 > sv0:
            crop[:, sv0 - uv0[1] : sv1 - uv0[1], su0 - uv0[0] : su1 - uv0[0]] = canvas[
                :, sv0:sv1, su0:su1
            ]
        rgb = colourize(crop, node_radius=0)
        rgb = (0.55 * rgb + 0.45 * 255).astype(np.uint8)  # faded, so tracks stand out
        img = np.asarray(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_NEAREST), np.uint8)
        # world of the crop's pixel (0, 0) corner
        x_origin = grid.x0 + (uv0[0] - 0.5) * grid.resolution
        y_origin = grid.y0 - (uv0[1] - 0.5) * grid.resolution
        sx = w / ((uv1[0] - uv0[0]) * grid.resolution)  # output px per metre
        sy = h / ((uv1[1] - uv0[1]) * grid.resolution)
    else:
        img = np.full((h, w, 3), 255, np.uint8)
        x_origin, y_origin, sx, sy = float(lo[0]), float(hi[1]), scale, scale
    img = np.ascontiguousarray(img, dtype=np.uint8)

    def px(xy: F64) -> F64:
        return np.column_stack([(xy[:, 0] - x_origin) * sx, (y_origin - xy[:, 1]) * sy])

    order = [("gps", "dots", 2), ("truth", "line", 4), ("per_frame", "dots", 2),
             ("filtered", "line", 2), ("smoothed", "line", 2)]  # fmt: skip
    items = []
    for name, style, width in order:
        if name in tracks and len(tracks[name]):
            _polyline(img, px(np.asarray(tracks[name], np.float64)), COLOURS[name], style, width)
            items.append((name, COLOURS[name], style))
    out = np.full((h + 40, w, 3), 255, np.uint8)
    out[40:] = img
    _text(out, title, (8, 26), 0.6)
    if items:
        _legend(out, items, 8, 48)
    mag = float(10 ** np.floor(np.log10(span / 4)))
    bar_m = max(m * mag for m in (1, 2, 5) if m * mag <= span / 4)
    bar_px = int(bar_m * sx)
    y0 = h + 40 - 16
    cv2.line(out, (w - 16 - bar_px, y0), (w - 16, y0), (0, 0, 0), 3)
    _text(out, f"{bar_m:g} m", (w - 16 - bar_px, y0 - 8))
    return out


def _ticks(lo: float, hi: float, n: int = 5) -> F64:
    step = (hi - lo) / n
    mag = 10 ** np.floor(np.log10(step))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= step), default=step)
    return np.arange(np.ceil(lo / step) * step, hi + 1e-9, step)


def line_chart(
    series: Mapping[str, Series],
    title: str,
    xlabel: str,
    ylabel: str,
    ylim: tuple[float, float] | None = None,
    size: tuple[int, int] = (900, 360),
) -> Image:
    """Series on linear axes; y values above the limit are drawn at the top edge."""
    w, h = size
    left, right, top, bottom = 70, 20, 36, 50
    img = np.full((h, w, 3), 255, np.uint8)
    xs = np.concatenate([s.x for s in series.values()]) if series else np.zeros(1)
    x0, x1 = float(np.nanmin(xs)), float(np.nanmax(xs))
    x1 = x1 if x1 > x0 else x0 + 1
    if ylim is None:
        ys = np.concatenate([s.y[np.isfinite(s.y)] for s in series.values()] + [np.zeros(1)])
        ylim = (0.0, float(max(ys.max(), 1e-6)) * 1.05)
    y0, y1 = ylim
    pw, ph = w - left - right, h - top - bottom

    def to_px(x: F64, y: F64) -> F64:
        yc = np.clip(y, y0, y1)
        return np.column_stack([left + (x - x0) / (x1 - x0) * pw, top + (y1 - yc) / (y1 - y0) * ph])

    for t in _ticks(y0, y1):
        yy = round(top + (y1 - t) / (y1 - y0) * ph)
        cv2.line(img, (left, yy), (left + pw, yy), (225, 225, 225), 1)
        _text(img, f"{t:g}", (8, yy + 5), 0.45)
    for t in _ticks(x0, x1):
        xx = round(left + (t - x0) / (x1 - x0) * pw)
        cv2.line(img, (xx, top), (xx, top + ph), (235, 235, 235), 1)
        _text(img, f"{t:g}", (xx - 10, top + ph + 18), 0.45)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (0, 0, 0), 1)
    for s in series.values():
        _polyline(img, to_px(s.x, s.y), s.colour, s.style, 2)
    _text(img, title, (left, 24), 0.6)
    _text(img, xlabel, (left + pw // 2 - 40, h - 10), 0.5)
    _text(img, ylabel, (8, top - 8), 0.45)
    if series:
        items = [(n, s.colour, s.style) for n, s in series.items()]
        lw = 14 + max(cv2.getTextSize(n, FONT, 0.5, 1)[0][0] for n in series) + 36
        _legend(img, items, left + pw - lw - 6, top + 6)
    return img


def stack(images: list[Image]) -> Image:
    """Images one above the other (padded to the widest)."""
    w = max(i.shape[1] for i in images)
    rows = [np.pad(i, ((0, 0), (0, w - i.shape[1]), (0, 0)), constant_values=255) for i in images]
    return np.concatenate(rows, axis=0)


def side_by_side(images: list[Image]) -> Image:
    h = max(i.shape[0] for i in images)
    cols = [np.pad(i, ((0, h - i.shape[0]), (0, 0), (0, 0)), constant_values=255) for i in images]
    return np.concatenate(cols, axis=1)
