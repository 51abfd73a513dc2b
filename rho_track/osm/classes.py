"""OSM semantic classes (docs/ARCHITECTURE.md, OSM classes) and the tag -> class mapping.

Three raster channels: areas, ways, nodes. In each channel index 0 means empty and
class ``i`` (0-based position in its list) is stored as ``i + 1``; where features of
several classes overlap, the first class in list order wins.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

AREAS: tuple[str, ...] = ("building", "parking", "playground", "grass", "park", "forest", "water")
WAYS: tuple[str, ...] = (
    "fence",
    "wall",
    "hedge",
    "kerb",
    "building_outline",
    "cycleway",
    "path",
    "road",
    "busway",
    "tree_row",
)
NODES: tuple[str, ...] = (
    "tree",
    "stone",
    "crossing",
    "lamp",
    "traffic_signal",
    "bus_stop",
    "stop_sign",
    "junction",
    "bus_stop_position",
    "gate",
    "bollard",
    "shop",
    "restaurant",
    "bar",
    "pharmacy",
    "fuel",
    "bicycle_parking",
    "charging_station",
    "parking_entrance",
    "atm",
    "toilets",
    "vending_machine",
    "fountain",
    "waste_basket",
    "bench",
    "post_box",
    "artwork",
    "recycling",
    "give_way",
    "clock",
    "fire_hydrant",
    "pole",
    "street_cabinet",
)
CHANNELS: tuple[tuple[str, ...], ...] = (AREAS, WAYS, NODES)
CHANNEL_NAMES: tuple[str, ...] = ("areas", "ways", "nodes")

Tags = Mapping[str, str]

ROAD_HIGHWAYS = frozenset(
    {
        "motorway",
        "trunk",
        "primary",
        "secondary",
        "tertiary",
        "unclassified",
        "residential",
        "service",
        "living_street",
        "motorway_link",
        "trunk_link",
        "primary_link",
        "secondary_link",
        "tertiary_link",
        "road",
        "track",
    }
)
PATH_HIGHWAYS = frozenset({"footway", "path", "pedestrian", "steps", "bridleway", "corridor"})


def class_value(channel: int, name: str) -> int:
    """Raster value (1-based) of class ``name`` in ``channel``."""
    return CHANNELS[channel].index(name) + 1


def is_underground(tags: Tags) -> bool:
    """True for features below ground: negative layer or level, tunnels, underground."""
    for key in ("layer", "level"):
        value = tags.get(key)
        if value is not None:
            try:
                if float(value.split(";")[0]) < 0:
                    return True
            except ValueError:
                pass
    if tags.get("location") in {"underground", "underwater"}:
        return True
    if tags.get("tunnel") in {"yes", "culvert", "flooded"}:
        return True
    if tags.get("building") == "underground" or tags.get("parking") == "underground":
        return True
    return False


def _first(rules: tuple[tuple[str, Callable[[Tags], bool]], ...], tags: Tags) -> str | None:
    for name, rule in rules:
        if rule(tags):
            return name
    return None


def _has(key: str, *values: str) -> Callable[[Tags], bool]:
    if not values:
        return lambda t: key in t and t[key] != "no"
    vs = frozenset(values)
    return lambda t: t.get(key) in vs


# Rules are listed in class order so the first class in list order wins.
_AREA_RULES: tuple[tuple[str, Callable[[Tags], bool]], ...] = (
    ("building", _has("building")),
    ("parking", _has("amenity", "parking")),
    ("playground", _has("leisure", "playground")),
    (
        "grass",
        lambda t: (
            t.get("landuse") in {"grass", "meadow", "village_green", "recreation_ground"}
            or t.get("natural") in {"grassland", "heath", "scrub"}
            or t.get("leisure") == "garden"
        ),
    ),
    ("park", _has("leisure", "park")),
    ("forest", lambda t: t.get("landuse") == "forest" or t.get("natural") == "wood"),
    (
        "water",
        lambda t: (
            t.get("natural") == "water"
            or t.get("waterway") == "riverbank"
            or t.get("landuse") in {"reservoir", "basin"}
        ),
    ),
)

_WAY_RULES: tuple[tuple[str, Callable[[Tags], bool]], ...] = (
    ("fence", _has("barrier", "fence")),
    ("wall", _has("barrier", "wall", "retaining_wall")),
    ("hedge", _has("barrier", "hedge")),
    ("kerb", _has("barrier", "kerb")),
    # building_outline comes from building polygons, not from linear ways
    ("cycleway", _has("highway", "cycleway")),
    ("path", lambda t: t.get("highway") in PATH_HIGHWAYS),
    ("road", lambda t: t.get("highway") in ROAD_HIGHWAYS),
    ("busway", _has("highway", "busway", "bus_guideway")),
    ("tree_row", _has("natural", "tree_row")),
)

_NODE_RULES: tuple[tuple[str, Callable[[Tags], bool]], ...] = (
    ("tree", _has("natural", "tree")),
    ("stone", _has("natural", "stone")),
    ("crossing", _has("highway", "crossing")),
    ("lamp", _has("highway", "street_lamp")),
    ("traffic_signal", _has("highway", "traffic_signals")),
    ("bus_stop", _has("highway", "bus_stop")),
    ("stop_sign", _has("highway", "stop")),
    ("junction", _has("highway", "motorway_junction")),
    ("bus_stop_position", _has("public_transport", "stop_position")),
    ("gate", _has("barrier", "gate")),
    ("bollard", _has("barrier", "bollard")),
    ("shop", _has("shop")),
    ("restaurant", _has("amenity", "restaurant")),
    ("bar", _has("amenity", "bar", "pub")),
    ("pharmacy", _has("amenity", "pharmacy")),
    ("fuel", _has("amenity", "fuel")),
    ("bicycle_parking", _has("amenity", "bicycle_parking")),
    ("charging_station", _has("amenity", "charging_station")),
    ("parking_entrance", _has("amenity", "parking_entrance")),
    ("atm", _has("amenity", "atm")),
    ("toilets", _has("amenity", "toilets")),
    ("vending_machine", _has("amenity", "vending_machine")),
    ("fountain", _has("amenity", "fountain")),
    ("waste_basket", _has("amenity", "waste_basket")),
    ("bench", _has("amenity", "bench")),
    ("post_box", _has("amenity", "post_box")),
    ("artwork", _has("tourism", "artwork")),
    ("recycling", _has("amenity", "recycling")),
    ("give_way", _has("highway", "give_way")),
    ("clock", _has("amenity", "clock")),
    ("fire_hydrant", _has("emergency", "fire_hydrant")),
    ("pole", lambda t: t.get("power") == "pole" or t.get("man_made") == "utility_pole"),
    ("street_cabinet", _has("man_made", "street_cabinet")),
)

assert tuple(n for n, _ in _AREA_RULES) == AREAS
assert tuple(n for n, _ in _WAY_RULES) == tuple(w for w in WAYS if w != "building_outline")
assert tuple(n for n, _ in _NODE_RULES) == NODES


def area_class(tags: Tags) -> str | None:
    """Area class of a closed way or multipolygon, or None."""
    return _first(_AREA_RULES, tags)


def way_class(tags: Tags) -> str | None:
    """Linear class of a way, or None (building outlines come from building areas)."""
    if tags.get("area") == "yes" and tags.get("highway") in PATH_HIGHWAYS | ROAD_HIGHWAYS:
        return None  # a pedestrian square is not a line
    return _first(_WAY_RULES, tags)


def node_class(tags: Tags) -> str | None:
    """Point class of a node, or None."""
    return _first(_NODE_RULES, tags)
