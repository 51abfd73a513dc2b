"""Objects placed on a world: trees, thin posts, invented (unmapped) objects, clutter.

Every function draws in place on a ``World`` with a seeded ``numpy.random.Generator`` and
counts what it did in ``World.stats``. ``clear`` marks the keep-clear corridors along
roads and paths, where cameras travel: clutter and invented objects never go there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rho_track.osm.map import OsmMap
from rho_track.osm.parse import LineFeature
from sequences.synth.world import M_BUILDING, M_CLUTTER, M_CROWN, M_FOREST, M_PARK, M_POST, World
from sequences.synth.world_config import WorldConfig

F64 = NDArray[np.float64]

CAR_COLOURS = np.array(
    [(30, 30, 34), (200, 200, 204), (140, 20, 24), (30, 50, 110), (120, 122, 126), (230, 230, 230)],
    np.float32,
)
POST_HEIGHTS_M = {
    "lamp": 7.0,
    "pole": 8.0,
    "traffic_signal": 3.6,
    "stop_sign": 2.4,
    "give_way": 2.4,
    "bus_stop": 2.8,
    "bollard": 1.0,
    "fire_hydrant": 0.8,
    "post_box": 1.3,
    "waste_basket": 1.0,
    "clock": 3.5,
    "gate": 1.5,
}
# Nodes that lie on the road way in OSM but stand at its side in reality.
ROADSIDE_POSTS = frozenset({"traffic_signal", "stop_sign", "give_way", "bus_stop"})


def _crown_colour(rng: np.random.Generator) -> tuple[int, int, int]:
    c = np.array([58, 96, 46]) * rng.uniform(0.75, 1.25) + rng.normal(0, 8, 3)
    r, g, b = (int(v) for v in np.clip(c, 0, 255))
    return (r, g, b)


def random_tree(w: World, xy: F64, rng: np.random.Generator, scale: float = 1.0) -> None:
    """A seeded tree (crown radius 1.5-4 m, crown base 2-4 m, top 6-16 m) at ``xy``."""
    top = float(rng.uniform(6.0, 16.0)) * scale
    radius = float(np.clip(rng.uniform(0.22, 0.32) * top, 1.5, 4.5))
    cbase = float(np.clip(rng.uniform(0.2, 0.35) * top, 2.0, 4.5))
    w.add_tree((float(xy[0]), float(xy[1])), radius, cbase, top, _crown_colour(rng))


@dataclass
class Furnishing:
    """What the object placers share: the world being built, its map and config, the
    random stream, the keep-clear corridors, and the ways as world polylines (with their
    widths; ``roads``: the road ways')."""

    w: World
    m: OsmMap
    cfg: WorldConfig
    rng: np.random.Generator
    clear: NDArray[np.bool_]
    ways: list[LineFeature]
    lines: list[F64]
    widths: list[float]
    roads: list[tuple[F64, float]]


def add_vegetation(fur: Furnishing) -> None:
    """Mapped trees (nodes), tree rows (every ``tree_row_spacing_m``), and seeded trees in
    forests (on a jittered lattice) and, sparsely, in parks."""
    w, m, cfg, rng, clear = fur.w, fur.m, fur.cfg, fur.rng, fur.clear
    st = w.stats
    for p in m.data.points:
        if p.cls != "tree":
            continue
        if rng.random() < cfg.missing_in_world:
            st["missing in world: tree"] += 1
            continue
        random_tree(w, m.to_xy(p.lonlat), rng)
        st["trees"] += 1
    for ln in m.data.lines:
        if ln.cls != "tree_row":
            continue
        pts, _ = _along(m.to_xy(ln.lonlat), cfg.tree_row_spacing_m)
        for q in pts:
            random_tree(w, q, rng)
            st["trees (tree rows)"] += 1
    g = w.grid
    for mat, spacing in (
        (M_FOREST, cfg.forest_tree_spacing_m),
        (M_PARK, 4 * cfg.tree_row_spacing_m),
    ):
        step = max(1, round(spacing / g.resolution))
        vv, uu = np.mgrid[step // 2 : g.height : step, step // 2 : g.width : step]
        vv = vv.ravel() + rng.integers(-step // 3, step // 3 + 1, vv.size)
        uu = uu.ravel() + rng.integers(-step // 3, step // 3 + 1, uu.size)
        ok = (vv >= 0) & (vv < g.height) & (uu >= 0) & (uu < g.width)
        vv, uu = vv[ok], uu[ok]
        ok = (w.material[vv, uu] == mat) & ~clear[vv, uu]
        for q in g.pixel_to_world(np.stack([uu[ok], vv[ok]], -1).astype(np.float64)):
            random_tree(w, q, rng, scale=1.1 if mat == M_FOREST else 1.0)
            st["trees (seeded in areas)"] += 1


def _along(line: F64, spacing: float) -> tuple[F64, F64]:
    seg = np.diff(line, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    keep = lens > 1e-6
    if not keep.any():
        return np.zeros((0, 2)), np.zeros((0, 2))
    seg, lens, start = seg[keep], lens[keep], line[:-1][keep]
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    s = np.arange(0.5 * (cum[-1] % spacing), cum[-1], spacing)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = ((s - cum[i]) / lens[i])[:, None]
    return start[i] + seg[i] * t, seg[i] / lens[i][:, None]


def _nearest_segment(c: F64, a: F64, b: F64) -> tuple[int, float, F64]:
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum((ab**2).sum(1), 1e-9), 0, 1)
    d = np.hypot(*(a + ab * t[:, None] - c).T)
    i = int(np.argmin(d))
    return i, float(d[i]), ab[i] / max(float(np.hypot(*ab[i])), 1e-9)


def add_points(fur: Furnishing) -> None:
    """Thin posts for lamps, poles, signals, signs, bollards and small street furniture.
    Signals and signs mapped on a road way stand at its edge (both sides for signals)."""
    w, m, cfg, rng, roads, clear = fur.w, fur.m, fur.cfg, fur.rng, fur.roads, fur.clear
    st = w.stats
    if roads:
        a = np.concatenate([p[:-1] for p, _ in roads])
        b = np.concatenate([p[1:] for p, _ in roads])
        wd = np.concatenate([np.full(len(p) - 1, x) for p, x in roads])
    for p in m.data.points:
        h = POST_HEIGHTS_M.get(p.cls)
        if h is None:
            continue
        if rng.random() < cfg.missing_in_world:
            st[f"missing in world: {p.cls}"] += 1
            continue
        c = m.to_xy(p.lonlat)
        spots = [c]
        if p.cls in ROADSIDE_POSTS and roads:
            i, d, f = _nearest_segment(c, a, b)
            if d < 1.0:
                lft = np.array([-f[1], f[0]])
                off = 0.5 * wd[i] + 0.4
                spots = (
                    [c + off * lft, c - off * lft] if p.cls == "traffic_signal" else [c - off * lft]
                )
        for q in spots:
            v, u = w.cell(q)
            if clear[v[0], u[0]] and p.cls not in ROADSIDE_POSTS:
                st[f"not built (on a travelled way): {p.cls}"] += 1
                continue
            w.add_post((float(q[0]), float(q[1])), h * float(rng.uniform(0.9, 1.1)))
            if p.cls == "lamp":
                w.lamps.append((float(q[0]), float(q[1]), h))
        st[f"posts: {p.cls}"] += 1


def _roadside_spots(
    lines: list[F64], widths: list[float], spacing: float, rng: np.random.Generator, extra: float
) -> list[tuple[F64, F64, float]]:
    """Seeded spots beside ways: (point, tangent, side offset) with ~1 per ``spacing``."""
    out: list[tuple[F64, F64, float]] = []
    for p, wd in zip(lines, widths, strict=True):
        pts, tan = _along(p, spacing)
        for q, t in zip(pts, tan, strict=True):
            jitter = rng.uniform(-0.4, 0.4) * spacing
            side = 1.0 if rng.random() < 0.5 else -1.0
            out.append((q + t * jitter, t, side * (0.5 * wd + extra)))
    return out


def add_unmapped(fur: Furnishing) -> None:
    """Map staleness the other way: invented trees and posts the map does not have, about
    ``unmapped_in_world`` per mapped one, beside roads and paths."""
    w, lines, widths, cfg, rng, clear = fur.w, fur.lines, fur.widths, fur.cfg, fur.rng, fur.clear
    n_mapped = w.stats["trees"] + sum(v for k, v in w.stats.items() if k.startswith("posts:"))
    n = round(cfg.unmapped_in_world * n_mapped)
    spots = _roadside_spots(lines, widths, 25.0, rng, 1.2)
    if n == 0 or not spots:
        return
    for k in rng.choice(len(spots), size=min(n, len(spots)), replace=False):
        q, t, off = spots[int(k)]
        pos = q + off * np.array([-t[1], t[0]])
        v, u = w.cell(pos)
        if clear[v[0], u[0]] or w.height[v[0], u[0]] > 0.3:
            continue
        if rng.random() < 0.5:
            random_tree(w, pos, rng)
            w.stats["unmapped in world: tree"] += 1
        else:
            w.add_post((float(pos[0]), float(pos[1])), float(rng.uniform(2.5, 8.0)))
            w.stats["unmapped in world: post"] += 1


def add_clutter(fur: Furnishing) -> None:
    """Unmapped clutter as seeded boxes: parked cars at the edge of roads >= 6 m wide,
    people beside paths and sidewalks, bins. Nothing inside the keep-clear corridors."""
    w, ways, lines, widths = fur.w, fur.ways, fur.lines, fur.widths
    cfg, rng, clear = fur.cfg, fur.rng, fur.clear
    road = [(p, wd) for ln, p, wd in zip(ways, lines, widths, strict=True) if ln.cls == "road"]
    big = [(p, wd) for p, wd in road if wd >= 6.0]
    kinds = (
        ("car", [p for p, _ in big], [wd for _, wd in big], cfg.cars_per_100m, -0.8),
        ("person", lines, widths, cfg.people_per_100m, 0.6),
        ("bin", lines, widths, cfg.bins_per_100m, 0.9),
    )
    for kind, ls, ws, per100, extra in kinds:
        if per100 <= 0 or not ls:
            continue
        for q, t, off in _roadside_spots(ls, ws, 100.0 / per100, rng, extra):
            pos = q + off * np.array([-t[1], t[0]])
            yaw = float(np.degrees(np.arctan2(t[0], t[1])))
            if kind == "car":
                size, h = (float(rng.uniform(4.0, 4.8)), 1.8), float(rng.uniform(1.4, 1.6))
                c = CAR_COLOURS[rng.integers(len(CAR_COLOURS))] * rng.uniform(0.85, 1.1)
            elif kind == "person":
                size, h = (0.45, 0.45), float(rng.uniform(1.55, 1.9))
                c = rng.uniform(30, 200, 3)
                yaw += float(rng.uniform(0, 90))
            else:
                size, h, c = (0.6, 0.6), 1.1, np.array([50.0, 80.0, 60.0])
            col = (int(c[0]), int(c[1]), int(c[2]))
            if _box_hits(w, pos, size, yaw, clear):
                continue
            if w.add_box((float(pos[0]), float(pos[1])), size, yaw, h, M_CLUTTER, col):
                w.stats[f"clutter: {kind}"] += 1


def _box_hits(w: World, pos: F64, size: tuple[float, float], yaw: float, clear: NDArray) -> bool:
    """Whether a box's footprint touches a keep-clear corridor or a tall object."""
    r = 0.5 * float(np.hypot(*size))
    v, u = w._disc_cells((float(pos[0]), float(pos[1])), r)
    mats = w.material[v, u]
    tall = (w.height[v, u] > 0.3) & (mats != M_CROWN)
    return bool(
        clear[v, u].any() or tall.any() or (mats == M_BUILDING).any() or (mats == M_POST).any()
    )
