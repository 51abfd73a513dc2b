"""Shared fixtures: the grid town as an OSM file, a map and a synthetic scene (built once)."""

from __future__ import annotations

from pathlib import Path

import pytest

from rho_track.osm import OsmMap, load_map
from sequences.synth import SynthConfig, SynthScene
from tests.sequences.synth.fixtures import ORIGIN, grid_town


@pytest.fixture(scope="session")
def town_osm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return grid_town(tmp_path_factory.mktemp("town") / "town.osm")


@pytest.fixture(scope="session")
def town_map(town_osm: Path) -> OsmMap:
    return load_map(town_osm, origin=ORIGIN)


@pytest.fixture(scope="session")
def town_scene(town_map: OsmMap) -> SynthScene:
    return SynthScene.build(town_map, seed=7, config=SynthConfig(width=256, height=128))
