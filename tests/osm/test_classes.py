from __future__ import annotations

import pytest

from rho_track.osm.classes import (
    AREAS,
    NODES,
    WAYS,
    area_class,
    class_value,
    is_underground,
    node_class,
    way_class,
)


def test_class_lists_have_the_design_sizes() -> None:
    assert (len(AREAS), len(WAYS), len(NODES)) == (7, 10, 33)
    assert class_value(0, "building") == 1 and class_value(2, "street_cabinet") == 33


@pytest.mark.parametrize(
    ("tags", "expected"),
    [
        ({"building": "yes", "leisure": "park"}, "building"),  # first in list order wins
        ({"building": "no"}, None),
        ({"amenity": "parking"}, "parking"),
        ({"natural": "wood"}, "forest"),
        ({"natural": "water"}, "water"),
        ({"landuse": "residential"}, None),
    ],
)
def test_area_classes(tags, expected) -> None:
    assert area_class(tags) == expected


@pytest.mark.parametrize(
    ("tags", "expected"),
    [
        ({"highway": "residential"}, "road"),
        ({"highway": "footway"}, "path"),
        ({"highway": "cycleway"}, "cycleway"),
        ({"highway": "busway"}, "busway"),
        ({"barrier": "fence", "highway": "footway"}, "fence"),
        ({"highway": "pedestrian", "area": "yes"}, None),
        ({"natural": "tree_row"}, "tree_row"),
        ({"building": "yes"}, None),
    ],
)
def test_way_classes(tags, expected) -> None:
    assert way_class(tags) == expected


@pytest.mark.parametrize(
    ("tags", "expected"),
    [
        ({"natural": "tree"}, "tree"),
        ({"highway": "street_lamp"}, "lamp"),
        ({"amenity": "pub"}, "bar"),
        ({"shop": "bakery"}, "shop"),
        ({"emergency": "fire_hydrant"}, "fire_hydrant"),
        ({"name": "x"}, None),
    ],
)
def test_node_classes(tags, expected) -> None:
    assert node_class(tags) == expected


@pytest.mark.parametrize(
    ("tags", "expected"),
    [
        ({"layer": "-1"}, True),
        ({"layer": "1"}, False),
        ({"level": "-2;-1"}, True),
        ({"tunnel": "yes"}, True),
        ({"location": "underground"}, True),
        ({"layer": "bogus"}, False),
        ({}, False),
    ],
)
def test_underground(tags, expected) -> None:
    assert is_underground(tags) is expected
