"""Colour pictures of semantic canvases and tiles, with a legend of the classes shown."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.errors import RhoTrackError
from rho_track.io_utils import atomic_write_bytes
from rho_track.osm.classes import AREAS, CHANNELS, NODES, WAYS

BACKGROUND = (255, 255, 255)
# RGB colour of each class (areas, ways, nodes: the names are unique across the three)
COLOURS: dict[str, tuple[int, int, int]] = {
    "building": (200, 150, 120),
    "parking": (200, 200, 200),
    "playground": (230, 200, 160),
    "grass": (170, 220, 150),
    "park": (130, 200, 120),
    "forest": (70, 150, 80),
    "water": (120, 170, 230),
    "fence": (120, 80, 40),
    "wall": (90, 60, 60),
    "hedge": (40, 110, 40),
    "kerb": (110, 110, 110),
    "building_outline": (140, 60, 40),
    "cycleway": (30, 110, 220),
    "path": (230, 120, 60),
    "road": (40, 40, 40),
    "busway": (200, 30, 160),
    "tree_row": (20, 140, 20),
    "tree": (0, 100, 0),
}
_DEFAULT_NODE = (220, 0, 0)


def _lut(
    names: tuple[str, ...], colours: dict[str, tuple[int, int, int]], default: tuple[int, int, int]
) -> NDArray[np.uint8]:
    lut = np.zeros((256, 3), np.uint8)
    for i, n in enumerate(names):
        lut[i + 1] = colours.get(n, default)
    return lut


_LUTS = (
    _lut(AREAS, COLOURS, (0, 0, 0)),
    _lut(WAYS, COLOURS, (0, 0, 0)),
    _lut(NODES, COLOURS, _DEFAULT_NODE),
)


def colourize(raster: NDArray[np.uint8], node_radius: int = 0) -> NDArray[np.uint8]:
    """``[3, H, W]`` semantic raster -> ``[H, W, 3]`` RGB picture (nodes over ways over areas)."""
    _, h, w = raster.shape
    rgb = np.empty((h, w, 3), np.uint8)
    rgb[:] = BACKGROUND
    for ch in range(3):
        m = raster[ch] > 0
        if ch == 2 and node_radius > 0:
            # grow dots so they are visible in a downscaled picture, keeping class values
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * node_radius + 1,) * 2)
            grown = np.asarray(cv2.dilate(raster[ch], k), np.uint8)
            m = grown > 0
            rgb[m] = _LUTS[ch][grown[m]]
            continue
        rgb[m] = _LUTS[ch][raster[ch][m]]
    return rgb


# The credit the OpenStreetMap licence (ODbL) requires on every picture of its data
OSM_CREDIT = "\u00a9 OpenStreetMap contributors"
OSM_CREDIT_ASCII = "(c) OpenStreetMap contributors"  # for OpenCV's Hershey fonts


def with_legend(rgb: NDArray[np.uint8], raster: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Append a legend panel listing the classes present in ``raster``."""
    entries: list[tuple[str, tuple[int, int, int]]] = []
    for ch, names in enumerate(CHANNELS):
        present = np.unique(raster[ch])
        for v in present[present > 0]:
            r, g, b = (int(c) for c in _LUTS[ch][int(v)])
            entries.append((names[int(v) - 1], (r, g, b)))
    row_h, panel_w = 22, 210
    h = max(rgb.shape[0], row_h * (len(entries) + 2))
    out = np.full((h, rgb.shape[1] + panel_w, 3), 255, np.uint8)
    out[: rgb.shape[0], : rgb.shape[1]] = rgb
    x = rgb.shape[1] + 10
    cv2.putText(
        out, "OSM classes", (x, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA
    )
    for i, (name, colour) in enumerate(entries):
        y = row_h * (i + 2)
        cv2.rectangle(out, (x, y - 12), (x + 16, y + 2), colour, -1)
        cv2.rectangle(out, (x, y - 12), (x + 16, y + 2), (0, 0, 0), 1)
        cv2.putText(
            out, name, (x + 24, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
    cv2.putText(
        out,
        OSM_CREDIT_ASCII,
        (x, h - 8),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.38,
        (80, 80, 80),
        1,
        cv2.LINE_AA,
    )
    return out


CREDIT_BAND_PX = 16


def with_credit(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The picture above a white band holding the OpenStreetMap credit (widened to fit
    the text when the picture is narrower)."""
    (tw, _), base = cv2.getTextSize(OSM_CREDIT_ASCII, cv2.FONT_HERSHEY_SIMPLEX, 0.38, 1)
    h, w = rgb.shape[:2]
    out = np.full((h + CREDIT_BAND_PX, max(w, tw + 8), 3), 255, np.uint8)
    out[:h, :w] = rgb
    cv2.putText(out, OSM_CREDIT_ASCII, (4, h + CREDIT_BAND_PX - base - 1),
                cv2.FONT_HERSHEY_SIMPLEX, 0.38, (80, 80, 80), 1, cv2.LINE_AA)  # fmt: skip
    return out


def write_png(path: str | os.PathLike[str], rgb: NDArray[np.uint8]) -> Path:
    """Encode an RGB picture as PNG and write it atomically."""
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise RhoTrackError(f"{p}: output must be a .png file")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RhoTrackError(f"{p}: PNG encoding failed")
    return atomic_write_bytes(p, buf.tobytes())
