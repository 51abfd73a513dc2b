"""Read OSM extracts (.osm XML, .osm.pbf, .osm.bz2, .osm.gz) with pyosmium.

Geometry stays geographic (lon, lat) here; projection into a local ENU frame happens
when a map is built (``rho_track.osm.map.load_map``), so one extract can be projected
around any origin (a map's own, or a sequence log's).

Clipped extracts are tolerated: a way whose nodes lie partly outside the extract keeps
each run of >= 2 consecutive valid nodes as its own line; an area whose ring cannot be
closed is dropped by pyosmium's area assembler. Both are counted in ``OsmData.stats``.
"""

from __future__ import annotations

import os
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import osmium
from osmium.osm.mutable import Node, Relation, Way

from rho_track._logger import logger
from rho_track.errors import MapError
from rho_track.osm.classes import area_class, is_underground, node_class, way_class

F64 = np.ndarray

SUPPORTED_SUFFIXES = (".osm", ".osm.pbf", ".pbf", ".osm.bz2", ".osm.gz", ".xml")


@dataclass
class Polygon:
    """One outer ring with its holes, ``[N x 2] (lon, lat)`` arrays, rings closed."""

    exterior: F64
    holes: list[F64] = field(default_factory=list)


@dataclass
class AreaFeature:
    cls: str
    polygons: list[Polygon]
    tags: dict[str, str]
    osm_id: int  # the originating way or relation id


@dataclass
class LineFeature:
    cls: str
    lonlat: F64  # [N x 2]
    tags: dict[str, str]
    osm_id: int


@dataclass
class PointFeature:
    cls: str
    lonlat: F64  # [2]
    tags: dict[str, str]
    osm_id: int


@dataclass
class OsmData:
    """Classified features of one extract, in geographic coordinates."""

    path: Path
    areas: list[AreaFeature]
    lines: list[LineFeature]
    points: list[PointFeature]
    lonlat_bounds: tuple[float, float, float, float]  # (min_lon, min_lat, max_lon, max_lat)
    stats: Counter[str]

    def class_counts(self) -> dict[str, int]:
        """Number of features per class (buildings also count as building_outline)."""
        c: Counter[str] = Counter()
        for a in self.areas:
            c[a.cls] += 1
        for ln in self.lines:
            c[ln.cls] += 1
        for p in self.points:
            c[p.cls] += 1
        return dict(sorted(c.items()))


def _ring(ring: osmium.osm.OuterRing | osmium.osm.InnerRing) -> F64 | None:
    pts = [(n.lon, n.lat) for n in ring if n.location.valid()]
    if len(pts) < 3:
        return None
    return np.asarray(pts, np.float64)


def _valid_runs(nodes: osmium.osm.WayNodeList) -> list[F64]:
    runs: list[list[tuple[float, float]]] = [[]]
    for n in nodes:
        if n.location.valid():
            runs[-1].append((n.lon, n.lat))
        elif runs[-1]:
            runs.append([])
    return [np.asarray(r, np.float64) for r in runs if len(r) >= 2]


class _Collected:
    def __init__(self) -> None:
        self.stats: Counter[str] = Counter()
        self.areas: list[AreaFeature] = []
        self.lines: list[LineFeature] = []
        self.points: list[PointFeature] = []
        self.lons: list[float] = []
        self.lats: list[float] = []


def _collect(source: str) -> _Collected:
    """One pass of pyosmium over ``source`` (locations + assembled areas)."""
    c = _Collected()
    stats, areas, lines, points, lons, lats = c.stats, c.areas, c.lines, c.points, c.lons, c.lats
    fp = osmium.FileProcessor(source).with_locations().with_areas()
    obj: Any
    for obj in fp:
        if obj.is_node():
            stats["nodes"] += 1
            loc = obj.location
            if not loc.valid():
                continue
            lons.append(loc.lon)
            lats.append(loc.lat)
            tags = obj.tags
            if tags.get("natural") == "tree":
                stats["natural=tree nodes"] += 1
            if len(tags) == 0:
                continue
            cls = node_class(tags)
            if cls is None:
                continue
            if is_underground(tags):
                stats["dropped underground"] += 1
                continue
            points.append(PointFeature(cls, np.array([loc.lon, loc.lat]), dict(tags), obj.id))
        elif obj.is_way():
            stats["ways"] += 1
            tags = obj.tags
            if "building" in tags:
                stats["building ways"] += 1
            if "highway" in tags:
                stats["highway ways"] += 1
            n_valid = sum(1 for n in obj.nodes if n.location.valid())
            if n_valid < len(obj.nodes):
                stats["clipped ways"] += 1
            cls = way_class(tags)
            if cls is None:
                continue
            if is_underground(tags):
                stats["dropped underground"] += 1
                continue
            runs = _valid_runs(obj.nodes)
            if not runs:
                stats["dropped lines (no valid part)"] += 1
                continue
            if len(runs) > 1 or n_valid < len(obj.nodes):
                stats["lines kept in part"] += 1
            t = dict(tags)
            lines.extend(LineFeature(cls, r, t, obj.id) for r in runs)
        elif obj.is_relation():
            stats["relations"] += 1
        elif obj.is_area():
            tags = obj.tags
            cls = area_class(tags)
            if cls is None:
                continue
            if is_underground(tags):
                stats["dropped underground"] += 1
                continue
            polys: list[Polygon] = []
            for outer in obj.outer_rings():
                ext = _ring(outer)
                if ext is None:
                    continue
                holes = [h for h in (_ring(r) for r in obj.inner_rings(outer)) if h is not None]
                polys.append(Polygon(ext, holes))
            if not polys:
                stats["dropped areas (degenerate)"] += 1
                continue
            if not obj.from_way():
                stats["multipolygons"] += 1
            areas.append(AreaFeature(cls, polys, dict(tags), obj.orig_id()))
    return c


def _by_id(e: Any) -> int:
    return int(e.id)


def _sorted_copy(source: str, folder: str) -> str:
    """Write ``source`` sorted by type then id (as the area assembler needs; Overpass
    exports often are not) to a temporary .osm.pbf and return its path."""
    nodes: list[Node] = []
    ways: list[Way] = []
    rels: list[Relation] = []
    o: Any
    for o in osmium.FileProcessor(source):
        if o.is_node():
            loc = (o.location.lon, o.location.lat) if o.location.valid() else None
            nodes.append(Node(id=o.id, version=o.version or 1, location=loc, tags=dict(o.tags)))
        elif o.is_way():
            refs = [n.ref for n in o.nodes]
            ways.append(Way(id=o.id, version=o.version or 1, nodes=refs, tags=dict(o.tags)))
        elif o.is_relation():
            members = [(m.type, m.ref, m.role) for m in o.members]
            rels.append(
                Relation(id=o.id, version=o.version or 1, members=members, tags=dict(o.tags))
            )
    out = os.path.join(folder, "sorted.osm.pbf")
    writer = osmium.SimpleWriter(out)
    try:
        for n in sorted(nodes, key=_by_id):
            writer.add_node(n)
        for w in sorted(ways, key=_by_id):
            writer.add_way(w)
        for r in sorted(rels, key=_by_id):
            writer.add_relation(r)
    finally:
        writer.close()
    return out


def parse_osm(path: str | os.PathLike[str]) -> OsmData:
    """Parse and classify an OSM extract. Raises MapError on any unusable file."""
    p = Path(path)
    if not p.exists():
        raise MapError(f"{p}: no such file")
    if not p.is_file():
        raise MapError(f"{p}: not a file")
    name = p.name.lower()
    if not name.endswith(SUPPORTED_SUFFIXES):
        raise MapError(
            f"{p}: unknown OSM file type (expected one of {', '.join(SUPPORTED_SUFFIXES)})"
        )
    if p.stat().st_size == 0:
        raise MapError(f"{p}: empty file")

    try:
        try:
            c = _collect(str(p))
        except RuntimeError as e:
            if "out of order" not in str(e):
                raise
            logger.info("%s is not sorted by id; reading a sorted copy", p)
            with tempfile.TemporaryDirectory() as tmp:
                c = _collect(_sorted_copy(str(p), tmp))
    except RuntimeError as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if "EOF" in msg or "truncated" in msg.lower():
            raise MapError(f"{p}: truncated or corrupt OSM file ({msg})") from None
        raise MapError(f"{p}: not a readable OSM file ({msg})") from None
    except (ValueError, OSError) as e:
        raise MapError(f"{p}: not a readable OSM file ({e})") from None
    stats, areas, lines, points, lons, lats = c.stats, c.areas, c.lines, c.points, c.lons, c.lats

    if not lons:
        raise MapError(f"{p}: empty extract (no nodes with a location)")
    if not (areas or lines or points):
        raise MapError(f"{p}: no mappable features (none of the OSM classes rho-track draws)")
    lo = np.asarray(lons)
    la = np.asarray(lats)
    bounds = (float(lo.min()), float(la.min()), float(lo.max()), float(la.max()))
    logger.debug("parsed %s: %d areas, %d lines, %d points", p, len(areas), len(lines), len(points))
    return OsmData(p, areas, lines, points, bounds, stats)
