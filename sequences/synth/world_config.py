"""How a world is built from OSM: resolution, untagged building heights, how stale the map
is against the world (objects missing or invented), the clutter along the ways."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rho_track.config import check
from rho_track.errors import ConfigError
from sequences.synth.world import WORLD_RESOLUTION_M


@dataclass(frozen=True)
class WorldConfig:
    """How a world is built from OSM (change it with ``rho_track.config.override``)."""

    resolution_m: float = WORLD_RESOLUTION_M  # cell size of the world rasters
    building_height_range_m: tuple[float, float] = (8.0, 25.0)  # untagged buildings
    level_height_m: float = 3.0  # building:levels x this
    missing_in_world: float = 0.05  # fraction of mapped objects not built (staleness)
    unmapped_in_world: float = 0.05  # invented objects per mapped object (staleness)
    cars_per_100m: float = 3.0  # parked cars along roads of >= 6 m
    people_per_100m: float = 1.0  # pedestrians along paths and sidewalks
    bins_per_100m: float = 0.5
    forest_tree_spacing_m: float = 7.0
    tree_row_spacing_m: float = 8.0
    keep_clear_m: float = 1.6  # clutter never within this of a way's centre line
    margin_m: float = 0.0  # world beyond the map's bounding box

    def __post_init__(self) -> None:
        check(
            self,
            positive=("resolution_m", "level_height_m", "forest_tree_spacing_m",
                      "tree_row_spacing_m"),
            non_negative=("unmapped_in_world", "cars_per_100m", "people_per_100m",
                          "bins_per_100m", "keep_clear_m", "margin_m"),
            fraction=("missing_in_world",),
        )  # fmt: skip
        h = self.building_height_range_m
        if len(h) != 2 or not (0.0 < h[0] <= h[1] and math.isfinite(h[1])):
            raise ConfigError(
                f"WorldConfig.building_height_range_m must be a range 0 < lo <= hi, got {h!r}"
            )
