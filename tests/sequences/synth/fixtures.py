"""A small hand-made town for the synthetic-data tests: a 3 x 3 street grid 100 m apart
(shared nodes at the junctions), buildings with a height tag, with levels and untagged,
a footway, a crossing, lamps, trees and a fence, inside corners at +-130 m."""

from __future__ import annotations

from pathlib import Path

from tests.osm.fixtures import ORIGIN, OsmXml, square

STREETS = (-100.0, 0.0, 100.0)
TAGGED_BUILDING = (15.0, 15.0, 45.0, 45.0)  # height=15
LEVELS_BUILDING = (55.0, 15.0, 85.0, 45.0)  # building:levels=4 -> 12 m
UNTAGGED_BUILDING = (15.0, 55.0, 45.0, 85.0)  # seeded 8-25 m
CROSSING_XY = (0.0, 50.0)  # on the street x = 0


def grid_town(path: Path) -> Path:
    o = OsmXml()
    for x, y in square(-130.0, -130.0, 130.0, 130.0):
        o.node(x, y)
    nid = {(x, y): o.node(x, y) for x in STREETS for y in STREETS}
    crossing = o.node(*CROSSING_XY, {"highway": "crossing"})
    for x in STREETS:  # north-south streets
        refs = [nid[(x, STREETS[0])], nid[(x, STREETS[1])]]
        refs += [crossing, nid[(x, STREETS[2])]] if x == 0.0 else [nid[(x, STREETS[2])]]
        o.way(refs, {"highway": "residential"})
    for y in STREETS:  # east-west streets, the middle one wider
        hw = "secondary" if y == 0.0 else "residential"
        o.way([nid[(x, y)] for x in STREETS], {"highway": hw})
    o.polygon(square(*TAGGED_BUILDING), {"building": "yes", "height": "15"})
    o.polygon(square(*LEVELS_BUILDING), {"building": "yes", "building:levels": "4"})
    o.polygon(square(*UNTAGGED_BUILDING), {"building": "yes"})
    o.polygon(square(-85.0, 15.0, -15.0, 85.0), {"leisure": "park"})
    a, b = o.node(-90.0, -90.0), o.node(-10.0, -10.0)
    o.way([a, b], {"highway": "footway"})
    for x in (-80.0, -60.0, -40.0, -20.0):
        o.node(x, 10.0, {"natural": "tree"})
        o.node(x, -8.5, {"highway": "street_lamp"})
    f1, f2 = o.node(20.0, -20.0), o.node(80.0, -20.0)
    o.way([f1, f2], {"barrier": "fence"})
    return o.write(path)


__all__ = ["CROSSING_XY", "ORIGIN", "grid_town"]
