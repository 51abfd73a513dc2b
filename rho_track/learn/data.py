"""Training and evaluation samples from a synthetic dataset (sequences.synth.dataset).

A sample is one panorama (in one variation), its model inputs (SUM views or one pinhole
view, with intrinsics), the map tile the model matches against, and the ground truth in
tile pixels. The tile centre simulates a GPS prior as OrienterNet does: the true position
plus a uniform per-axis offset of at most ``max_offset_m`` (smaller than the tile half-size,
so the truth is always inside the tile).

A pinhole sample (``camera="pinhole"``, or a key ``(i, "pinhole")``: the mixed batches of
``train``) is one pinhole view cut from the same panorama, as a dashcam or a phone sees
it: the model's view size, a horizontal FoV drawn from ``pinhole_hfov_deg``, looking at a
yaw drawn within ``pinhole_yaw_deg`` of the heading (the ground-truth yaw is the view's),
pitched and rolled by up to ``pinhole_tilt_deg``. A RHO model matches it with its pinhole
branch alone. A dataset of pinhole logs (``rho-track dataset``) holds pinhole frames, not
panoramas: every sample of it is its stored frame (resized to the model's view width,
with its own intrinsics), whatever kind is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from rho_track.camera import pinhole_from_equirect
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.model.configs import ModelConfig
from rho_track.model.inputs import views_from_panorama, views_from_pinhole

CAMERAS = ("panorama", "pinhole")


@dataclass(frozen=True)
class SampleConfig:
    split: str = "train"
    variations: tuple[str, ...] = ("clean",)  # drawn uniformly per sample
    max_offset_m: float = 16.0  # GPS prior: truth + U(-max, max) per axis
    seed: int = 0
    deterministic: bool = False  # evaluation: the same offset/variation per index always
    camera: str = "panorama"  # the kind of sample an index gives (a key (i, kind) overrides)
    pinhole_hfov_deg: tuple[float, float] = (60.0, 120.0)  # drawn uniformly per sample
    pinhole_yaw_deg: float = 180.0  # the view's yaw: heading + U(-this, this)
    pinhole_tilt_deg: float = 3.0  # pitch and roll: U(-this, this) each

    def __post_init__(self) -> None:
        if self.camera not in CAMERAS:
            raise ConfigError(f"camera must be one of {CAMERAS}, got {self.camera!r}")
        lo, hi = self.pinhole_hfov_deg
        if not 0.0 < lo <= hi < 180.0:
            raise ConfigError(f"pinhole_hfov_deg must be 0 < lo <= hi < 180, got {lo}, {hi}")
        if not 0.0 <= self.pinhole_yaw_deg <= 180.0 or not 0.0 <= self.pinhole_tilt_deg <= 30:
            raise ConfigError("pinhole_yaw_deg must be in [0, 180], pinhole_tilt_deg in [0, 30]")
        from sequences.synth.dataset_reader import SPLITS

        check(self, non_negative=("max_offset_m", "seed"), one_of={"split": SPLITS})
        if not self.variations:
            raise ConfigError("SampleConfig.variations must name at least one variation, got ()")


class TrainingSamples(Dataset[dict[str, Any]]):
    """``torch`` dataset over one split of a ``SynthDataset``."""

    def __init__(self, root: str, model_cfg: ModelConfig, cfg: SampleConfig) -> None:
        from sequences.synth.dataset_reader import SynthDataset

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

    def __getitem__(self, key: int | tuple[int, str]) -> dict[str, Any]:
        i, camera = key if isinstance(key, tuple) else (key, self.cfg.camera)
        rng = self._rng(i)
        var = self.cfg.variations[int(rng.integers(len(self.cfg.variations)))]
        pano = np.asarray(self.split.images[i, self.ds.variations.index(var)])
        x, y, yaw = (float(v) for v in self.split.poses[i])
        off = rng.uniform(-self.cfg.max_offset_m, self.cfg.max_offset_m, 2)
        if self.ds.camera_model == "pinhole":  # a dataset of pinhole frames
            assert self.split.K is not None
            views, K = views_from_pinhole(pano, np.asarray(self.split.K[i]), self.model_cfg)
        elif camera == "pinhole":
            views, K, dyaw = self._pinhole(pano, np.random.default_rng(rng.integers(2**63)))
            yaw = (yaw + dyaw) % 360.0
        else:
            views, K = views_from_panorama(pano, self.model_cfg)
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

    def _pinhole(self, pano: np.ndarray, rng: np.random.Generator) -> tuple[Any, Any, float]:
        """One pinhole view ``[1,3,h,w]``, its K ``[1,3,3]`` and its yaw from the heading."""
        c, m = self.cfg, self.model_cfg
        hfov = float(rng.uniform(*c.pinhole_hfov_deg))
        dyaw = float(rng.uniform(-c.pinhole_yaw_deg, c.pinhole_yaw_deg))
        pitch, roll = (float(v) for v in rng.uniform(-c.pinhole_tilt_deg, c.pinhole_tilt_deg, 2))
        view, K = pinhole_from_equirect(
            pano, (m.view_width, m.view_height), hfov, dyaw, pitch, roll
        )
        t = torch.from_numpy(np.ascontiguousarray(view)).permute(2, 0, 1)[None]
        return t, torch.from_numpy(K).float()[None], dyaw
