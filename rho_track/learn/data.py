"""Training and evaluation samples from a synthetic dataset (sequences.synth.dataset).

A sample is one panorama (in one variation), its model inputs (SUM views or one pinhole
view, with intrinsics), the map tile the model matches against, and the ground truth in
tile pixels. The tile centre simulates a GPS prior as OrienterNet does: the true position
plus a uniform per-axis offset of at most ``max_offset_m`` (smaller than the tile half-size,
so the truth is always inside the tile).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from rho_track.errors import ConfigError
from rho_track.model.configs import ModelConfig
from rho_track.model.inputs import views_from_panorama


@dataclass(frozen=True)
class SampleConfig:
    split: str = "train"
    variations: tuple[str, ...] = ("clean",)  # drawn uniformly per sample
    max_offset_m: float = 16.0  # GPS prior: truth + U(-max, max) per axis
    seed: int = 0
    deterministic: bool = False  # evaluation: the same offset/variation per index always


class TrainingSamples(Dataset[dict[str, Any]]):
    """``torch`` dataset over one split of a ``SynthDataset``."""

    def __init__(self, root: str, model_cfg: ModelConfig, cfg: SampleConfig) -> None:
        from sequences.synth.dataset import SynthDataset

        self.ds = SynthDataset(root)
        self.split = self.ds.split(cfg.split)
        for v in cfg.variations:
            if v not in self.ds.variations:
                raise ConfigError(f"variation {v!r} is not in {root} ({self.ds.variations})")
        if not 0 <= cfg.max_offset_m < model_cfg.tile_half_size_m - 1.0:
            raise ConfigError("max_offset_m must be below the tile half-size")
        self.model_cfg = model_cfg
        self.cfg = cfg
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.split)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _rng(self, i: int) -> np.random.Generator:
        key = [self.cfg.seed, i] if self.cfg.deterministic else [self.cfg.seed, self.epoch, i]
        return np.random.default_rng(np.random.SeedSequence(key))

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = self._rng(i)
        var = self.cfg.variations[int(rng.integers(len(self.cfg.variations)))]
        pano = np.asarray(self.split.images[i, self.ds.variations.index(var)])
        views, K = views_from_panorama(pano, self.model_cfg)
        x, y, yaw = (float(v) for v in self.split.poses[i])
        off = rng.uniform(-self.cfg.max_offset_m, self.cfg.max_offset_m, 2)
        raster, grid = self.ds.tile(x + off[0], y + off[1], self.model_cfg.tile_half_size_m)
        u, v = grid.world_to_pixel((x, y))
        return {
            "views": views,
            "K": K,
            "map": torch.from_numpy(raster.astype(np.int64)),
            "gt": torch.tensor([u, v, yaw], dtype=torch.float32),
            "tile_origin": torch.tensor([grid.x0, grid.y0], dtype=torch.float64),
            "index": i,
            "variation": var,
        }
