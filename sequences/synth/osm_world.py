"""Build a 2.5D world from a real OSM extract.

Ground first (area textures, sidewalks, paths, roads, lane markings, zebra crossings),
then buildings extruded to ``height`` or ``building:levels`` x 3 m (else a seeded
8-25 m), fences/walls/hedges along their ways, trees (nodes, tree rows, forests) as trunk
+ crown, thin posts (lamps, poles, bollards, signals, signs). Two kinds of realism:
unmapped clutter (parked cars, people, bins) and map staleness both ways (a fraction of
mapped objects left out of the world, and invented objects of mapped kinds that the map
does not have). Counts of all of it land in ``World.stats``.
"""

from __future__ import annotations

import re

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.osm.map import OsmMap
from rho_track.osm.raster import grid_for_bounds
from sequences.synth.objects import (
    Furnishing,
    add_clutter,
    add_points,
    add_unmapped,
    add_vegetation,
)
from sequences.synth.textures import bake_albedo
from sequences.synth.world import (
    BASE_COLOURS,
    M_BUILDING,
    M_CYCLEWAY,
    M_FENCE,
    M_FOREST,
    M_GRASS,
    M_HEDGE,
    M_MARKING,
    M_PARK,
    M_PARKING,
    M_PATH,
    M_PLAYGROUND,
    M_ROAD,
    M_SIDEWALK,
    M_WALL,
    M_WATER,
    SHIFT,
    World,
    empty_world,
    make_styles,
)
from sequences.synth.world_config import WorldConfig

F64 = NDArray[np.float64]

ROAD_WIDTHS_M: dict[str, float] = {
    "motorway": 14.0,
    "trunk": 12.0,
    "primary": 12.0,
    "secondary": 10.0,
    "tertiary": 8.0,
    "unclassified": 6.5,
    "residential": 6.0,
    "living_street": 5.0,
    "service": 4.0,
    "track": 3.0,
    "road": 6.0,
    "busway": 7.0,
    "bus_guideway": 4.0,
    "pedestrian": 5.0,
    "footway": 2.5,
    "path": 1.5,
    "steps": 2.0,
    "bridleway": 2.0,
    "corridor": 2.0,
    "cycleway": 2.5,
}
LINK_WIDTH_M = 6.0
SIDEWALK_WIDTH_M = 2.5
SIDEWALK_HEIGHT_M = 0.1
SIDEWALK_HIGHWAYS = frozenset({"primary", "secondary", "tertiary", "residential", "unclassified"})
AREA_MATERIALS = {
    "parking": M_PARKING,
    "playground": M_PLAYGROUND,
    "grass": M_GRASS,
    "park": M_PARK,
    "forest": M_FOREST,
    "water": M_WATER,
}


def _number(text: str | None) -> float | None:
    if not text:
        return None
    m = re.match(r"\s*([0-9]+(?:[.,][0-9]+)?)", text)
    return float(m.group(1).replace(",", ".")) if m else None


def way_width_m(tags: dict[str, str]) -> float:
    """Surface width of a road/path from ``width``, ``lanes`` or its highway class."""
    w = _number(tags.get("width"))
    if w is not None and 0.5 <= w <= 40:
        return w
    hw = tags.get("highway", "road")
    lanes = _number(tags.get("lanes"))
    if lanes is not None and 1 <= lanes <= 8 and hw not in {"footway", "path", "cycleway"}:
        return max(3.25 * lanes, 3.0)
    if hw.endswith("_link"):
        return LINK_WIDTH_M
    return ROAD_WIDTHS_M.get(hw, 6.0)


def building_height_m(tags: dict[str, str], cfg: WorldConfig, rng: np.random.Generator) -> float:
    """``height`` tag, else ``building:levels`` x level height, else seeded uniform."""
    h = _number(tags.get("height"))
    if h is not None and 2.0 <= h <= 300.0:
        return h
    lv = _number(tags.get("building:levels"))
    if lv is not None and 1 <= lv <= 100:
        return lv * cfg.level_height_m
    return float(rng.uniform(*cfg.building_height_range_m))


def _resample(line: F64, step: float) -> tuple[F64, F64]:
    """Points every ``step`` m along a polyline and the unit tangents there."""
    seg = np.diff(line, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    keep = lens > 1e-6
    if not keep.any():
        return np.zeros((0, 2)), np.zeros((0, 2))
    line = np.vstack([line[:1], line[1:][keep]])
    seg, lens = seg[keep], lens[keep]
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    s = np.arange(0.0, cum[-1], step) + 0.5 * (cum[-1] % step)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[i]) / lens[i]
    pts = line[i] + seg[i] * t[:, None]
    return pts, seg[i] / lens[i][:, None]


def build_world(m: OsmMap, cfg: WorldConfig | None = None, seed: int = 0) -> World:
    """The world of an OSM map (its ENU frame), reproducible from ``seed``."""
    cfg = cfg or WorldConfig()
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = m.grid.extent
    mg = cfg.margin_m
    w = empty_world((xmin - mg, ymin - mg), (xmax + mg, ymax + mg), cfg.resolution_m)
    w.styles = make_styles(rng)
    grid = grid_for_bounds((xmin - mg, ymin - mg), (xmax + mg, ymax + mg), cfg.resolution_m)
    assert grid == w.grid
    st = w.stats
    data = m.data
    xy = m.to_xy

    # ---- ground: areas (first class wins: draw in reverse class order), then ways
    for cls in ("water", "forest", "park", "grass", "playground", "parking"):
        for a in data.areas:
            if a.cls != cls:
                continue
            for poly in a.polygons:
                rings = [xy(poly.exterior)] + [xy(h) for h in poly.holes]
                w.fill_polygon(rings, AREA_MATERIALS[cls])
            st[f"area {cls}"] += 1
    ways = [ln for ln in data.lines if ln.cls in ("road", "busway", "path", "cycleway")]
    lines_xy = [xy(ln.lonlat) for ln in ways]
    widths = [way_width_m(ln.tags) for ln in ways]
    for ln, p, wd in zip(ways, lines_xy, widths, strict=True):
        if ln.cls == "road" and ln.tags.get("highway") in SIDEWALK_HIGHWAYS:
            w.draw_line(p, wd + 2 * SIDEWALK_WIDTH_M, M_SIDEWALK, SIDEWALK_HEIGHT_M)
    for ln, p, wd in zip(ways, lines_xy, widths, strict=True):
        if ln.cls in ("path", "cycleway"):
            w.draw_line(p, wd, M_CYCLEWAY if ln.cls == "cycleway" else M_PATH)
    for ln, p, wd in zip(ways, lines_xy, widths, strict=True):
        if ln.cls in ("road", "busway"):
            w.draw_line(p, wd, M_ROAD)
            st["roads"] += 1
    road_mask = w.material == M_ROAD
    for ln, p, wd in zip(ways, lines_xy, widths, strict=True):
        if ln.cls == "road" and wd >= 6.0:
            _centre_dashes(w, p, road_mask)
    road_segs = [
        (p, wd) for ln, p, wd in zip(ways, lines_xy, widths, strict=True) if ln.cls == "road"
    ]
    crossings = [xy(pt.lonlat) for pt in data.points if pt.cls == "crossing"]
    st["zebra crossings"] = _zebras(w, crossings, road_segs, road_mask)
    bake_albedo(w, rng)

    # keep-clear corridors along every way (clutter and invented objects avoid them)
    clear8 = np.zeros(w.material.shape, np.uint8)
    for p, wd in zip(lines_xy, widths, strict=True):
        _draw_mask(w, clear8, p, max(2 * cfg.keep_clear_m, wd - 2 * 1.7))
    clear = clear8.astype(bool)

    # ---- buildings, tallest last so it wins where footprints overlap
    blds = []
    for a in data.areas:
        if a.cls != "building":
            continue
        h = building_height_m(a.tags, cfg, rng)
        if rng.random() < cfg.missing_in_world:
            st["missing in world: building"] += 1
            continue
        blds.append((h, a, int(rng.integers(1, w.styles.size))))
    for h, a, sty in sorted(blds, key=lambda b: b[0]):
        for poly in a.polygons:
            rings = [xy(poly.exterior)] + [xy(hh) for hh in poly.holes]
            w.fill_polygon(rings, M_BUILDING, h, style=sty, keep_taller=True)
        st["buildings"] += 1

    # ---- barriers along their ways
    bar = {"fence": (M_FENCE, 0.25, (1.1, 1.8)), "wall": (M_WALL, 0.5, (0.8, 2.2))}
    bar["hedge"] = (M_HEDGE, 0.75, (1.0, 1.8))
    for ln in data.lines:
        if ln.cls not in bar:
            continue
        if rng.random() < cfg.missing_in_world:
            st[f"missing in world: {ln.cls}"] += 1
            continue
        mat, wd, hr = bar[ln.cls]
        h = 1.0 if ln.tags.get("barrier") == "retaining_wall" else float(rng.uniform(*hr))
        w.draw_line(xy(ln.lonlat), wd, mat, h, _jitter(rng, mat), exclude=clear, over_lower=True)
        st[ln.cls] += 1

    # ---- trees, posts, invented objects, clutter
    f = Furnishing(w, m, cfg, rng, clear, ways, lines_xy, widths, road_segs)
    for place in (add_vegetation, add_points, add_unmapped, add_clutter):
        place(f)
    return w


def _draw_mask(w: World, mask: NDArray[np.uint8], line: F64, width_m: float) -> None:
    pts = w.cv_points(line)
    if len(pts) >= 2:
        thick = max(1, round(width_m / w.grid.resolution))
        cv2.polylines(mask, [pts], False, 1, thick, cv2.LINE_8, SHIFT)


def _jitter(rng: np.random.Generator, mat: int) -> tuple[int, int, int]:
    c = BASE_COLOURS[mat] * rng.uniform(0.8, 1.15) + rng.normal(0, 6, 3)
    r, g, b = (int(v) for v in np.clip(c, 0, 255))
    return (r, g, b)


def _centre_dashes(w: World, line: F64, road: NDArray[np.bool_]) -> None:
    """Dashed centre line: 3 m paint, 6 m gap, one cell wide, only on road cells."""
    pts, _ = _resample(line, 0.2)
    if len(pts) < 2:
        return
    s = np.arange(len(pts)) * 0.2
    on = (s % 9.0) < 3.0
    v, u = w.cell(pts[on])
    keep = road[v, u]
    w.material[v[keep], u[keep]] = M_MARKING


def _zebras(
    w: World, crossings: list[F64], roads: list[tuple[F64, float]], road: NDArray[np.bool_]
) -> int:
    """Zebra stripes (0.5 m paint, 0.5 m gap, 3 m long along the road) at crossing nodes
    lying on a road; returns how many were drawn."""
    if not crossings or not roads:
        return 0
    a = np.concatenate([p[:-1] for p, _ in roads])
    b = np.concatenate([p[1:] for p, _ in roads])
    wd = np.concatenate([np.full(len(p) - 1, x) for p, x in roads])
    n = 0
    for c in crossings:
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum((ab**2).sum(1), 1e-9), 0, 1)
        d = np.hypot(*(a + ab * t[:, None] - c).T)
        i = int(np.argmin(d))
        if d[i] > 1.0:
            continue
        f = ab[i] / max(float(np.hypot(*ab[i])), 1e-9)
        lft = np.array([-f[1], f[0]])
        half = 0.5 * wd[i]
        for k in np.arange(-half + 0.25, half, 1.0):
            ctr = c + lft * (k + 0.25)
            ring = np.stack([ctr + 1.5 * f + 0.25 * lft, ctr + 1.5 * f - 0.25 * lft])
            ring = np.vstack([ring, ctr - 1.5 * f - 0.25 * lft, ctr - 1.5 * f + 0.25 * lft])
            sv, su, msk = w._mask_polygon([ring])
            msk &= road[sv, su]
            w.material[sv, su][msk] = M_MARKING
            w.albedo[sv, su][msk] = (232, 232, 226)
        n += 1
    return n


__all__ = [
    "M_ROAD",
    "M_SIDEWALK",
    "ROAD_WIDTHS_M",
    "WorldConfig",
    "build_world",
    "building_height_m",
    "way_width_m",
]
