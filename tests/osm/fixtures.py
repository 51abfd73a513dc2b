"""Hand-written OSM XML fixtures built from ENU coordinates around a known origin."""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

from rho_track.geo import LocalFrame

ORIGIN = (48.1, 11.5)  # lat, lon
FRAME = LocalFrame(*ORIGIN)


class OsmXml:
    """Collects nodes/ways/relations given in ENU metres and writes OSM XML."""

    def __init__(self) -> None:
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self.relations: list[str] = []
        self._next = 1

    def _id(self) -> int:
        i = self._next
        self._next += 1
        return i

    @staticmethod
    def _tags(tags: dict[str, str] | None) -> str:
        return "".join(f"<tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in (tags or {}).items())

    def node(self, x: float, y: float, tags: dict[str, str] | None = None) -> int:
        lat, lon, _ = FRAME.from_enu(x, y)
        i = self._id()
        self.nodes.append(
            f'<node id="{i}" version="1" lat="{float(lat):.10f}" lon="{float(lon):.10f}">'
            f"{self._tags(tags)}</node>"
        )
        return i

    def way(self, refs: list[int], tags: dict[str, str] | None = None) -> int:
        i = self._id()
        nds = "".join(f'<nd ref="{r}"/>' for r in refs)
        self.ways.append(f'<way id="{i}" version="1">{nds}{self._tags(tags)}</way>')
        return i

    def polygon(self, xy: list[tuple[float, float]], tags: dict[str, str] | None = None) -> int:
        refs = [self.node(x, y) for x, y in xy]
        return self.way([*refs, refs[0]], tags)

    def relation(self, members: list[tuple[int, str]], tags: dict[str, str]) -> int:
        i = self._id()
        ms = "".join(f'<member type="way" ref="{r}" role="{role}"/>' for r, role in members)
        self.relations.append(f'<relation id="{i}" version="1">{ms}{self._tags(tags)}</relation>')
        return i

    def write(self, path: Path) -> Path:
        body = "\n".join(self.nodes + self.ways + self.relations)
        path.write_text(
            f"<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\" generator=\"test\">\n"
            f"{body}\n</osm>\n"
        )
        return path


def square(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def hand_made_map(path: Path) -> Path:
    """A square building, a road, a tree, a multipolygon park with a hole (outer ring in
    two ways), a tunnel (dropped) and a clipped footway, inside corners at +-60.2 m."""
    o = OsmXml()
    for x, y in square(-60.2, -60.2, 60.2, 60.2):
        o.node(x, y)  # untagged corners fix the extract's bounds
    o.polygon(square(10.1, 10.1, 19.9, 19.9), {"building": "yes", "height": "12"})
    a, b = o.node(-40.1, -20.05), o.node(40.1, -20.05)
    o.way([a, b], {"highway": "residential"})
    o.node(30.1, -30.1, {"natural": "tree"})
    # park: outer ring split into two ways, one inner ring
    c = [o.node(x, y) for x, y in square(-49.9, 10.1, -10.1, 49.9)]
    w1 = o.way([c[0], c[1], c[2]])
    w2 = o.way([c[2], c[3], c[0]])
    inner = o.polygon(square(-39.9, 20.1, -20.1, 39.9))
    o.relation(
        [(w1, "outer"), (w2, "outer"), (inner, "inner")],
        {"type": "multipolygon", "leisure": "park"},
    )
    t1, t2 = o.node(-40.1, -40.05), o.node(40.1, -40.05)
    o.way([t1, t2], {"highway": "primary", "tunnel": "yes", "layer": "-1"})
    f2, f3 = o.node(0.0, -50.05), o.node(40.1, -50.05)
    o.way([999_999, f2, f3], {"highway": "footway"})  # node 999999 is not in the extract
    return o.write(path)
