"""A hand-written extract lands on exactly the hand-computed pixels and class values.

Grid of the fixture (corners at +-60.2 m, origin given): x0 = -60.5, y0 = 60.5, so
u = 2 x + 121 and v = 121 - 2 y. Areas are filled with their boundary snapped to the
nearest pixel centre (boundary pixels belong to the area, hole boundaries too).
"""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.osm import load_map
from rho_track.osm.classes import class_value
from tests.osm.fixtures import ORIGIN, hand_made_map


@pytest.fixture(scope="module")
def fixture_map(tmp_path_factory: pytest.TempPathFactory):
    path = hand_made_map(tmp_path_factory.mktemp("osm") / "hand.osm")
    return load_map(path, origin=ORIGIN)


def test_grid_is_the_hand_computed_one(fixture_map) -> None:
    g = fixture_map.grid
    assert (g.x0, g.y0, g.resolution) == (-60.5, 60.5, 0.5)
    assert (g.width, g.height) == (243, 243)
    np.testing.assert_allclose(g.world_to_pixel((10.0, 10.0)), (141.0, 101.0))


def test_building_and_outline(fixture_map) -> None:
    areas, ways = fixture_map.canvas[0], fixture_map.canvas[1]
    b = class_value(0, "building")
    expected = np.zeros_like(areas, bool)
    expected[81:102, 141:162] = True  # x 10.1..19.9 -> u 141..161, y -> v 81..101
    assert np.array_equal(areas == b, expected)
    ring = np.zeros_like(expected)
    ring[81:102, 141:162] = True
    ring[82:101, 142:161] = False
    assert np.array_equal(ways == class_value(1, "building_outline"), ring)


def test_road_is_one_pixel_row_and_tunnel_dropped(fixture_map) -> None:
    ways = fixture_map.canvas[1]
    road = ways == class_value(1, "road")
    expected = np.zeros_like(road)
    expected[161, 41:202] = True  # y = -20.05 -> v 161.1; x -40.1..40.1 -> u 41..201
    assert np.array_equal(road, expected)
    assert not ways[201].any()  # the tunnel at y = -40.05 (v 201) is not drawn


def test_clipped_footway_keeps_its_valid_part(fixture_map) -> None:
    path = fixture_map.canvas[1] == class_value(1, "path")
    expected = np.zeros_like(path)
    expected[221, 121:202] = True  # from x = 0 (the first node is missing) to 40.1
    assert np.array_equal(path, expected)
    assert fixture_map.data.stats["clipped ways"] == 1


def test_tree_is_one_dot(fixture_map) -> None:
    nodes = fixture_map.canvas[2]
    assert nodes[181, 181] == class_value(2, "tree")  # (30.1, -30.1) -> (181.2, 181.2)
    assert np.count_nonzero(nodes) == 1


def test_multipolygon_park_with_hole(fixture_map) -> None:
    park = fixture_map.canvas[0] == class_value(0, "park")
    expected = np.zeros_like(park)
    expected[21:102, 21:102] = True  # outer x -49.9..-10.1 -> u 21..101
    expected[42:81, 42:81] = False  # inner ring snapped to 41..81; its inside is the hole
    assert np.array_equal(park, expected)
    assert fixture_map.data.stats["multipolygons"] == 1


def test_nothing_else_is_drawn(fixture_map) -> None:
    areas = fixture_map.canvas[0]
    assert set(np.unique(areas)) == {0, class_value(0, "building"), class_value(0, "park")}
    assert set(np.unique(fixture_map.canvas[1])) == {
        0,
        class_value(1, "building_outline"),
        class_value(1, "road"),
        class_value(1, "path"),
    }


def test_first_class_in_list_order_wins(tmp_path) -> None:
    from tests.osm.fixtures import OsmXml, square

    o = OsmXml()
    for x, y in square(-20.2, -20.2, 20.2, 20.2):
        o.node(x, y)
    o.polygon(square(-10.1, -10.1, 10.1, 10.1), {"leisure": "park"})
    o.polygon(square(-5.1, -5.1, 5.1, 5.1), {"building": "yes"})  # inside the park
    o.node(1.0, 1.0, {"amenity": "bench"})
    o.node(1.0, 1.0, {"natural": "tree"})  # same pixel: tree comes first in NODES
    m = load_map(o.write(tmp_path / "prio.osm"), origin=ORIGIN)
    u, v = np.round(m.grid.world_to_pixel((0.0, 0.0))).astype(int)
    assert m.canvas[0, v, u] == class_value(0, "building")
    uu, vv = np.round(m.grid.world_to_pixel((1.0, 1.0))).astype(int)
    assert m.canvas[2, vv, uu] == class_value(2, "tree")
    assert np.count_nonzero(m.canvas[2]) == 1
