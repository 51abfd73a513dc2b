"""Camera trajectories on the OSM road graph.

The graph's vertices are OSM nodes where ways meet or end; its edges are the way pieces
between them, each with its surface width (``osm_world.way_width_m``). A trajectory is a
seeded random walk over connected edges (going straight is preferred at junctions, U-turns
only at dead ends), sampled every 2-5 m as Mapillary sequences are, at 1-15 m/s, with a
slowly varying lateral offset that stays within the way's surface, heading along the way
with jitter, and one camera height (2.0-2.6 m) per sequence.

With a ``World``, edges blocked by anything the camera cannot pass (a building over the
way, a low tree crown, a post) are left out, and frames whose offset would hit an object
fall back to the centre line.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rho_track._logger import logger
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.geo import wrap_yaw
from rho_track.osm.map import OsmMap
from sequences.synth.osm_world import way_width_m
from sequences.synth.world import M_CROWN, World

F64 = NDArray[np.float64]

DRIVE_CLASSES = frozenset({"road", "busway"})
WALK_CLASSES = frozenset({"road", "busway", "path", "cycleway"})
NO_DRIVE_HIGHWAYS = frozenset({"pedestrian", "steps", "footway", "track"})
MAX_LATERAL_OFFSET_M = 6.0  # cameras stay within this of a way's centre line
T0_NS = 1_700_000_000_000_000_000  # timestamps of synthetic sequences start here
TRAVEL_MODES = ("drive", "walk")


@dataclass(frozen=True)
class TrajectoryConfig:
    """Trajectory sampling (change it with ``rho_track.config.override``)."""

    travel_modes: tuple[str, ...] = ("drive", "walk")  # drive: roads; walk: roads and paths
    travel_weights: tuple[float, ...] = (0.7, 0.3)
    drive_speed_mps: tuple[float, float] = (3.0, 15.0)
    walk_speed_mps: tuple[float, float] = (1.0, 2.0)
    spacing_m: tuple[float, float] = (2.0, 5.0)  # nominal distance between frames
    spacing_jitter: float = 0.1  # relative, per frame
    camera_height_m: tuple[float, float] = (2.0, 2.6)
    heading_jitter_deg: float = 2.0  # std of an AR(1) heading perturbation
    lateral_step_m: float = 0.25  # std of the lateral offset's random walk per frame
    straight_bias: float = 2.0  # preference for going straight at junctions
    min_component_m: float = 300.0  # walks start only in components at least this long

    def __post_init__(self) -> None:
        modes = self.travel_modes
        if not modes or any(m not in TRAVEL_MODES for m in modes):
            raise ConfigError(
                f"TrajectoryConfig.travel_modes must be one or more of drive, walk, got {modes!r}"
            )
        p = self.travel_weights
        if len(p) != len(modes) or not all(math.isfinite(w) and w >= 0 for w in p) or sum(p) <= 0:
            raise ConfigError(
                "TrajectoryConfig.travel_weights must be one non-negative weight per travel "
                f"mode, not all 0, got {p!r}"
            )
        for name in ("drive_speed_mps", "walk_speed_mps", "spacing_m", "camera_height_m"):
            v = getattr(self, name)
            if len(v) != 2 or not (0.0 < v[0] <= v[1] and math.isfinite(v[1])):
                raise ConfigError(
                    f"TrajectoryConfig.{name} must be a range 0 < lo <= hi, got {v!r}"
                )
        if not 0.0 <= self.spacing_jitter < 1.0:  # a step of (1 +- jitter) x spacing
            raise ConfigError(
                f"TrajectoryConfig.spacing_jitter must be in [0, 1), got {self.spacing_jitter!r}"
            )
        check(self, non_negative=("heading_jitter_deg", "lateral_step_m", "min_component_m"))
        if not math.isfinite(self.straight_bias):  # any sign: < 0 prefers turning
            raise ConfigError(
                f"TrajectoryConfig.straight_bias must be finite, got {self.straight_bias!r}"
            )


@dataclass(frozen=True)
class Edge:
    a: int
    b: int
    line: F64  # [K x 2] ENU metres, from vertex a to vertex b
    width_m: float
    length_m: float


@dataclass
class RoadGraph:
    """Vertices ``[V x 2]`` (ENU m), edges, and per-vertex incident edge ids."""

    vertices: F64
    edges: list[Edge]
    incident: list[list[int]]
    component: NDArray[np.int64]  # per edge

    @classmethod
    def from_map(
        cls,
        m: OsmMap,
        travel_mode: str = "drive",
        world: World | None = None,
        keep: Callable[[F64], NDArray[np.bool_]] | None = None,
    ) -> RoadGraph:
        """The graph of ``travel_mode`` ("drive" | "walk") ways of a map. ``keep(points)`` (a
        boolean per ``[N x 2]`` point) restricts it to a region, cutting edges at its
        border; with ``world``, blocked edges are dropped."""
        if travel_mode not in ("drive", "walk"):
            raise ConfigError(f"unknown travel mode {travel_mode!r} (drive, walk)")
        classes = DRIVE_CLASSES if travel_mode == "drive" else WALK_CLASSES
        ways = [
            ln
            for ln in m.data.lines
            if ln.cls in classes
            and not (travel_mode == "drive" and ln.tags.get("highway") in NO_DRIVE_HIGHWAYS)
        ]
        keys = [np.round(ln.lonlat * 1e7).astype(np.int64) for ln in ways]
        count: dict[tuple[int, int], int] = {}
        for k in keys:
            for i, kk in enumerate(k):
                t = (int(kk[0]), int(kk[1]))
                count[t] = count.get(t, 0) + (2 if i in (0, len(k) - 1) else 1)
        vid: dict[tuple[int, int], int] = {}
        verts: list[F64] = []
        edges: list[Edge] = []
        for ln, k in zip(ways, keys, strict=True):
            xy = m.to_xy(ln.lonlat)
            width = way_width_m(ln.tags)
            start = 0
            for i in range(1, len(k)):
                t = (int(k[i][0]), int(k[i][1]))
                if count[t] < 2 and i < len(k) - 1:
                    continue
                piece = xy[start : i + 1]
                ends = []
                for j in (start, i):
                    tj = (int(k[j][0]), int(k[j][1]))
                    if tj not in vid:
                        vid[tj] = len(verts)
                        verts.append(xy[j])
                    ends.append(vid[tj])
                start = i
                if ends[0] == ends[1]:
                    continue
                for line, a, b in _kept_runs(piece, ends[0], ends[1], keep, verts):
                    length = float(np.hypot(*np.diff(line, axis=0).T).sum())
                    if length < 0.1 or (world is not None and edge_blocked(world, line)):
                        continue
                    edges.append(Edge(a, b, line, width, length))
        incident: list[list[int]] = [[] for _ in verts]
        for e_id, e in enumerate(edges):
            incident[e.a].append(e_id)
            incident[e.b].append(e_id)
        comp = _components(len(verts), edges)
        return cls(np.asarray(verts).reshape(-1, 2), edges, incident, comp)

    def component_lengths(self) -> dict[int, float]:
        out: dict[int, float] = {}
        for e, c in zip(self.edges, self.component, strict=True):
            out[int(c)] = out.get(int(c), 0.0) + e.length_m
        return out


def _kept_runs(
    piece: F64, a: int, b: int, keep: Callable[[F64], NDArray[np.bool_]] | None, verts: list[F64]
) -> list[tuple[F64, int, int]]:
    """The parts of an edge whose points pass ``keep`` (checked every metre): the whole
    edge, or runs that end at new dead-end vertices (appended to ``verts``)."""
    if keep is None:
        return [(piece, a, b)]
    dense = _resample(piece, 1.0)
    ok = np.asarray(keep(dense), bool)
    if ok.all():
        return [(piece, a, b)]
    out: list[tuple[F64, int, int]] = []
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for lo, hi in zip(np.r_[0, breaks + 1], np.r_[breaks, idx.size - 1], strict=True):
        i0, i1 = int(idx[lo]), int(idx[hi])
        if i1 - i0 < 1:
            continue
        ends = []
        for i, orig in ((i0, a), (i1, b)):
            if i in (0, len(dense) - 1):
                ends.append(orig)
            else:
                ends.append(len(verts))
                verts.append(dense[i])
        out.append((dense[i0 : i1 + 1], ends[0], ends[1]))
    return out


def _components(n_vertices: int, edges: list[Edge]) -> NDArray[np.int64]:
    parent = list(range(n_vertices))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for e in edges:
        ra, rb = find(e.a), find(e.b)
        if ra != rb:
            parent[ra] = rb
    return np.array([find(e.a) for e in edges], np.int64)


def obstructed(world: World, xy: F64, cam_clearance_m: float = 2.9) -> NDArray[np.bool_]:
    """Per point ``[N x 2]``: whether a camera cannot stand there (an object taller than
    a kerb, or a crown lower than ``cam_clearance_m``) within one cell."""
    pts = np.asarray(xy, np.float64).reshape(-1, 2)
    out = np.zeros(len(pts), bool)
    r = world.grid.resolution
    for dx, dy in ((0, 0), (r, 0), (-r, 0), (0, r), (0, -r)):
        v, u = world.cell(pts + np.array([dx, dy]))
        h = world.height[v, u]
        crown_ok = (world.material[v, u] == M_CROWN) & (world.base[v, u] > cam_clearance_m)
        out |= (h > 0.3) & ~crown_ok
    inside = world.grid.contains(pts)
    return out | ~inside


def edge_blocked(world: World, line: F64) -> bool:
    """Whether any point every 0.5 m along ``line`` is obstructed."""
    pts = _resample(line, 0.5)
    return bool(obstructed(world, pts).any())


def _resample(line: F64, step: float) -> F64:
    seg = np.diff(line, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    s = np.append(np.arange(0.0, cum[-1], step), cum[-1])
    return np.stack([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])], -1)


@dataclass(frozen=True)
class Trajectory:
    """Ground-truth camera poses of one sequence."""

    poses: F64  # [N x 3] (x_m, y_m, yaw_deg), map ENU
    timestamps_ns: NDArray[np.int64]  # [N]
    camera_height_m: float
    travel_mode: str
    speed_mps: float
    spacing_m: float


def _walk(graph: RoadGraph, length_m: float, cfg: TrajectoryConfig, rng: np.random.Generator):
    """A random walk of at least ``length_m``: the polyline ``[K x 2]`` and the surface
    width at each of its points."""
    comp_len = graph.component_lengths()
    if not comp_len:
        raise ConfigError("no road or path to put a camera on")
    need = cfg.min_component_m
    if max(comp_len.values()) < need:  # a small extract: walk its largest network
        need = max(comp_len.values())
        logger.debug("largest road network is %.0f m, below %.0f m", need, cfg.min_component_m)
    ok = [i for i, c in enumerate(graph.component) if comp_len[int(c)] >= need]
    w = np.array([graph.edges[i].length_m for i in ok])
    e_id = ok[int(rng.choice(len(ok), p=w / w.sum()))]
    e = graph.edges[e_id]
    forward = bool(rng.random() < 0.5)
    pts: list[F64] = []
    wid: list[F64] = []
    total = 0.0
    while True:
        line = e.line if forward else e.line[::-1]
        pts.append(line if not pts else line[1:])
        wid.append(np.full(len(pts[-1]), e.width_m))
        total += e.length_m
        if total >= length_m:
            break
        here = e.b if forward else e.a
        heading = line[-1] - line[-2]
        cands = [i for i in graph.incident[here] if i != e_id] or [e_id]
        scores = []
        for i in cands:
            c = graph.edges[i]
            nxt = c.line[1] - c.line[0] if c.a == here else c.line[-2] - c.line[-1]
            cos = float(np.dot(heading, nxt) / max(np.hypot(*heading) * np.hypot(*nxt), 1e-9))
            scores.append(np.exp(cfg.straight_bias * cos))
        sc = np.array(scores)
        e_id = cands[int(rng.choice(len(cands), p=sc / sc.sum()))]
        e = graph.edges[e_id]
        forward = e.a == here
    return np.concatenate(pts), np.concatenate(wid)


def sample_trajectory(
    graph: RoadGraph,
    n_frames: int,
    rng: np.random.Generator,
    cfg: TrajectoryConfig | None = None,
    travel_mode: str = "drive",
    world: World | None = None,
    t0_ns: int = T0_NS,
) -> Trajectory:
    """A seeded trajectory of ``n_frames`` frames on ``graph`` (built for ``travel_mode``)."""
    cfg = cfg or TrajectoryConfig()
    if n_frames < 1:
        raise ConfigError(f"a sequence needs at least one frame, got {n_frames}")
    spacing = float(rng.uniform(*cfg.spacing_m))
    speed = float(
        rng.uniform(*(cfg.drive_speed_mps if travel_mode == "drive" else cfg.walk_speed_mps))
    )
    cam_h = float(rng.uniform(*cfg.camera_height_m))
    steps = spacing * (1.0 + cfg.spacing_jitter * rng.uniform(-1, 1, max(n_frames - 1, 0)))
    s = np.concatenate([[0.0], np.cumsum(steps)]) + float(rng.uniform(1.0, 5.0))
    line, width = _walk(graph, float(s[-1]) + 6.0, cfg, rng)
    seg = np.diff(line, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])

    def at(q: F64) -> F64:
        q = np.clip(q, 0.0, cum[-1])
        return np.stack([np.interp(q, cum, line[:, 0]), np.interp(q, cum, line[:, 1])], -1)

    centre = at(s)
    chord = at(s + 1.5) - at(s - 1.5)
    tangent = chord / np.maximum(np.hypot(chord[:, 0], chord[:, 1]), 1e-9)[:, None]
    left = np.stack([-tangent[:, 1], tangent[:, 0]], -1)
    w_here = width[np.clip(np.searchsorted(cum, s) - 1, 0, len(width) - 1)]
    lim = np.where(w_here >= 6.0, w_here / 2 - 1.7, np.minimum(w_here / 2 - 0.5, 1.0))
    lim = np.clip(lim, 0.0, MAX_LATERAL_OFFSET_M)
    off = np.empty(n_frames)
    o = float(rng.uniform(-1.0, 1.0))  # in units of the local limit
    for i in range(n_frames):
        o = float(np.clip(o + rng.normal(0.0, cfg.lateral_step_m) / max(lim[i], 0.5), -1, 1))
        off[i] = o * lim[i]
    xy = centre + off[:, None] * left
    if world is not None:
        bad = obstructed(world, xy)
        xy[bad] = centre[bad]
    jit = np.empty(n_frames)
    j = 0.0
    for i in range(n_frames):
        j = 0.7 * j + np.sqrt(1 - 0.49) * rng.normal(0.0, cfg.heading_jitter_deg)
        jit[i] = j
    yaw = wrap_yaw(np.degrees(np.arctan2(tangent[:, 0], tangent[:, 1])) + jit)
    dt = np.diff(s) / speed * (1.0 + 0.05 * rng.uniform(-1, 1, max(n_frames - 1, 0)))
    t_ns = t0_ns + np.concatenate([[0], np.round(np.cumsum(dt) * 1e9)]).astype(np.int64)
    return Trajectory(np.column_stack([xy, yaw]), t_ns, cam_h, travel_mode, speed, spacing)


def pick_travel_mode(cfg: TrajectoryConfig, rng: np.random.Generator) -> str:
    """A seeded travel mode from ``cfg.travel_modes`` with ``cfg.travel_weights``."""
    p = np.asarray(cfg.travel_weights, np.float64)
    if len(p) != len(cfg.travel_modes) or p.min() < 0 or p.sum() <= 0:
        raise ConfigError(
            "trajectory travel_weights must be one non-negative weight per travel mode"
        )
    return cfg.travel_modes[int(rng.choice(len(cfg.travel_modes), p=p / p.sum()))]
