"""Where the sequential layer matches: the per-frame tile and the filter's tile.

The per-frame tile is the model's tile size on the frame's own GPS fix: the
single-image protocol the model was trained with. The filter's tile is centred on its
prediction, its half-size from the prediction's uncertainty (``filters.suggest_tile``:
3 sigma plus a margin, clamped) plus ``jitter_m`` and the border band ``margin_m``,
rounded up to ``step_m`` and at most ``max_half_size_m``; ``adaptive=False`` keeps the
per-frame size. Its centre moves by a seeded uniform offset of up to ``jitter_m`` per
axis (0 by default): the model prefers poses near the tile centre, and a jittered centre
makes that pull random rather than toward the prediction. The border band is cut from the
filter's volumes (``volumes.crop_volume``): the model's scores fall off within about its
BEV depth of the tile border, where the BEV reaches past the tile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters import Estimate, suggest_tile
from rho_track.config import check
from rho_track.osm.map import OsmMap, Tile, map_tile


@dataclass(frozen=True)
class TileConfig:
    per_frame_half_size_m: float | None = None  # None: the checkpoint's tile half-size
    adaptive: bool = True  # the filter's tile sized by its uncertainty
    min_half_size_m: float = 8.0  # of the filter's region, before the margin
    max_half_size_m: float = 64.0
    step_m: float = 8.0  # filter tile half-sizes are multiples of this
    jitter_m: float = 0.0  # filter tile centre: prediction + U(-j, j) per axis
    margin_m: float = 16.0  # border band cropped from filter volumes (the BEV's reach)
    search_half_size_m: float = 64.0  # the first tiles without GPS
    # a tile centre (GPS fix, filter prediction) off the map by at most this share of the
    # tile's half-size moves onto the map's edge, so a camera walking along the edge keeps
    # its volumes (0: no tile; bench_faults bavaria_small without odometry: per_frame
    # PR@5m 90.8 -> 95.0, filtered 89.2 -> 95.0)
    edge_reach: float = 0.5

    def __post_init__(self) -> None:
        check(
            self,
            positive=("per_frame_half_size_m", "min_half_size_m", "step_m",
                      "search_half_size_m"),
            non_negative=("jitter_m", "margin_m", "edge_reach"),
            at_least={"max_half_size_m": self.min_half_size_m},
        )  # fmt: skip

    @property
    def crop_m(self) -> float:
        """The band cut from each side of a filter volume."""
        return self.margin_m if self.adaptive else 0.0


def filter_half_size(c: TileConfig, est: Estimate, per_frame_half_m: float) -> float:
    """The filter tile's half-size: the region the filter needs (its uncertainty, plus the
    jitter) and the border band that is cropped from its volume."""
    if not c.adaptive:
        return per_frame_half_m
    m = c.crop_m
    _, half = suggest_tile(
        est, min_half_size_m=c.min_half_size_m, max_half_size_m=c.max_half_size_m - m
    )
    half += c.jitter_m + m
    return float(min(np.ceil(half / c.step_m) * c.step_m, c.max_half_size_m))


def filter_tile(
    osm: OsmMap, c: TileConfig, est: Estimate, per_frame_half_m: float, rng: np.random.Generator
) -> Tile | None:
    """The filter's tile around the prediction ``est``, its centre jittered."""
    j = c.jitter_m
    off = rng.uniform(-j, j, 2) if j > 0 else np.zeros(2)
    half = filter_half_size(c, est, per_frame_half_m)
    return tile_at(osm, c, est.pose[0] + off[0], est.pose[1] + off[1], half)


def tile_at(osm: OsmMap, c: TileConfig, x: float, y: float, half: float) -> Tile | None:
    """``map_tile`` with the config's reach past the map's edge (``edge_reach`` of the
    half-size): every tile of the sequential layer is cut here."""
    return map_tile(osm, x, y, half, c.edge_reach * half)
