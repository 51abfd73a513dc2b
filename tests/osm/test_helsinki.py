"""The bundled Helsinki extract: known element counts, and building pixels that cover the
footprints (checked against an independent even-odd point-in-polygon test)."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.osm import load_map
from rho_track.osm.classes import class_value


@pytest.fixture(scope="module")
def helsinki():
    return load_map("helsinki")


def test_known_counts(helsinki) -> None:
    s = helsinki.data.stats
    assert s["building ways"] == 433
    assert s["highway ways"] == 2650
    assert s["natural=tree nodes"] == 649
    assert helsinki.data.class_counts()["tree"] == 649
    assert s["clipped ways"] > 0  # the extract is clipped at its box: tolerated


def _inside(px: np.ndarray, py: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd ray casting: which points (px, py) are inside the closed ring [N x 2]."""
    x0, y0 = ring[:-1, 0], ring[:-1, 1]
    x1, y1 = ring[1:, 0], ring[1:, 1]
    crosses = (y0[:, None] > py) != (y1[:, None] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0[:, None] + (py - y0[:, None]) * (x1 - x0)[:, None] / (y1 - y0)[:, None]
    return np.count_nonzero(crosses & (px < xi), axis=0) % 2 == 1


def test_building_pixels_cover_footprints(helsinki) -> None:
    m = helsinki
    bmask = m.canvas[0] == class_value(0, "building")
    inside_total = covered = 0
    for area in m.data.areas:
        if area.cls != "building":
            continue
        for poly in area.polygons:
            rings = [m.to_xy(poly.exterior)] + [m.to_xy(h) for h in poly.holes]
            uv = m.grid.world_to_pixel(rings[0])
            u0, v0 = np.floor(uv.min(0)).astype(int)
            u1, v1 = np.ceil(uv.max(0)).astype(int)
            uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
            uu, vv = uu.ravel(), vv.ravel()
            ok = (uu >= 0) & (uu < m.grid.width) & (vv >= 0) & (vv < m.grid.height)
            uu, vv = uu[ok], vv[ok]
            xy = m.grid.pixel_to_world(np.stack([uu, vv], -1).astype(float))
            ins = np.zeros(len(uu), bool)
            for r in rings:
                ins ^= _inside(xy[:, 0], xy[:, 1], r)
            inside_total += int(ins.sum())
            covered += int(bmask[vv[ins], uu[ins]].sum())
    assert inside_total > 100_000  # the footprints are large: a meaningful sample
    assert covered / inside_total > 0.995


def test_building_pixels_lie_on_footprints(helsinki) -> None:
    """Precision: almost every building pixel is within one pixel of some footprint."""
    import cv2

    m = helsinki
    ref = np.zeros(m.canvas.shape[1:], np.uint8)
    for area in m.data.areas:
        if area.cls == "building":
            for poly in area.polygons:
                rings = [m.grid.world_to_pixel(m.to_xy(r)) for r in [poly.exterior, *poly.holes]]
                cv2.fillPoly(ref, [np.round(r * 256).astype(np.int32) for r in rings], 1, 8, 8)
    ref = cv2.dilate(ref, np.ones((3, 3), np.uint8))
    b = m.canvas[0] == class_value(0, "building")
    assert np.count_nonzero(b & (ref > 0)) / np.count_nonzero(b) > 0.999
