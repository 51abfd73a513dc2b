"""The world built from OSM: heights from tags, road widths, markings, objects, staleness."""

from __future__ import annotations

import numpy as np

from rho_track.osm import OsmMap
from sequences.synth.osm_world import build_world, way_width_m
from sequences.synth.world import (
    M_BUILDING,
    M_CROWN,
    M_FENCE,
    M_MARKING,
    M_POST,
    M_ROAD,
    M_TRUNK,
    World,
)
from sequences.synth.world_config import WorldConfig
from tests.sequences.synth.fixtures import (
    CROSSING_XY,
    LEVELS_BUILDING,
    TAGGED_BUILDING,
    UNTAGGED_BUILDING,
)


def _centre(box: tuple[float, float, float, float]) -> tuple[float, float]:
    return (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]))


def test_building_heights_from_tags(town_scene) -> None:
    w: World = town_scene.world
    assert w.material_at(_centre(TAGGED_BUILDING))[0] == M_BUILDING
    assert w.height_at(_centre(TAGGED_BUILDING))[0] == 15.0
    assert w.height_at(_centre(LEVELS_BUILDING))[0] == 12.0
    assert 8.0 <= w.height_at(_centre(UNTAGGED_BUILDING))[0] <= 25.0


def test_road_width_per_class(town_scene) -> None:
    w: World = town_scene.world
    # across the secondary street y = 0 at x = 50: 10 m of road surface
    ys = np.arange(-8.0, 8.0, 0.05)
    mats = w.material_at(np.stack([np.full_like(ys, 50.0), ys], -1))
    on = ys[(mats == M_ROAD) | (mats == M_MARKING)]
    assert abs((on.max() - on.min()) - 10.0) <= 0.6
    assert way_width_m({"highway": "residential"}) == 6.0
    assert way_width_m({"highway": "primary", "lanes": "4"}) == 13.0
    assert way_width_m({"highway": "service", "width": "3.5 m"}) == 3.5


def test_markings_zebra_trees_posts_fence(town_scene) -> None:
    w: World = town_scene.world
    # zebra: stripes across the street at the crossing node (paint every metre)
    xs = np.arange(-2.5, 2.5, 0.05)
    mats = w.material_at(np.stack([xs, np.full_like(xs, CROSSING_XY[1])], -1))
    assert (mats == M_MARKING).mean() > 0.3
    assert w.stats["zebra crossings"] == 1
    # dashed centre line on the 10 m street (3 m paint, 6 m gap)
    xs = np.arange(10.0, 90.0, 0.1)
    mats = w.material_at(np.stack([xs, np.zeros_like(xs)], -1))
    assert 0.2 < (mats == M_MARKING).mean() < 0.45
    for name in ("trunk", "crown", "post", "fence"):
        code = {"trunk": M_TRUNK, "crown": M_CROWN, "post": M_POST, "fence": M_FENCE}[name]
        assert (w.material == code).any(), name
    crown = w.material == M_CROWN
    assert np.all(w.base[crown] < w.height[crown]) and np.all(w.base[crown] > 0.5)


def test_staleness_and_clutter_are_configurable(town_map: OsmMap) -> None:
    none = build_world(town_map, WorldConfig(missing_in_world=1.0, unmapped_in_world=0.0), 1)
    assert not (none.material == M_BUILDING).any()
    assert none.stats["missing in world: building"] == 3
    assert none.stats["missing in world: tree"] == 4 and none.stats["trees"] == 0
    assert none.stats["missing in world: lamp"] == 4 and not none.lamps
    full = build_world(town_map, WorldConfig(missing_in_world=0.0, unmapped_in_world=1.0), 1)
    assert full.stats["buildings"] == 3 and full.stats["trees"] == 4
    invented = sum(v for k, v in full.stats.items() if k.startswith("unmapped in world"))
    assert invented >= 1
    assert sum(v for k, v in full.stats.items() if k.startswith("clutter")) >= 1


def test_world_is_reproducible(town_map: OsmMap) -> None:
    a = build_world(town_map, seed=3)
    b = build_world(town_map, seed=3)
    c = build_world(town_map, seed=4)
    for name in ("height", "base", "albedo", "material", "style"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
    assert a.albedo.tobytes() != c.albedo.tobytes()
