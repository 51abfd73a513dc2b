"""Model configurations: one frozen dataclass with defaults, named presets, strict overrides.

Presets (the paper's models and baselines, all in the same code):
- ``tiny``: RHO (SUM panorama branch + front pinhole branch, POF) small enough to train on
  2 CPU cores; the shipped checkpoint.
- ``paper``: RHO with the paper's hyperparameters (ResNet-101-style FPN image encoder,
  VGG-style U-Net map encoder, latent 128, matching 8, depth 0.5-32 m in 33 bins, 64 m
  tiles); trained from scratch here (no pretrained weights are available).
- ``orienternet_90`` / ``orienternet_120``: OrienterNet, one pinhole view (the panorama's
  front view at 90 / 120 deg FoV), single branch, no fusion; ``tiny``-sized encoders so all
  baselines share a training budget.
- ``orienternet_raw360``: OrienterNet fed the raw equirectangular panorama as if it were a
  pinhole image (no SUM): the whole panorama, resized to the view size, with the intrinsics
  of a pinhole whose focal length equals the panorama's angular resolution (f = W / 2 pi).
  The pinhole BEV projection then places column u at azimuth atan((u - cx) / f), within
  +-72 deg, while it really is at (u - cx) / f radians within +-180 deg: the paper's failing
  baseline, kept faithful to "OrienterNet on a panorama".
Ablations are overrides: ``fusion=none|prior_uv|prior_theta|pof`` and ``num_views=3|4|6|9``
(merge shapes of 120/90/60/40 deg views).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Literal

from rho_track.config import check, override
from rho_track.errors import ConfigError

Fusion = Literal["pof", "none", "prior_uv", "prior_theta"]
Architecture = Literal["rho", "pinhole", "raw360"]
ImageNorm = Literal["imagenet", "frame"]


@dataclass(frozen=True)
class ModelConfig:
    name: str = "tiny"
    architecture: Architecture = "rho"  # rho: SUM + pinhole; pinhole: one view; raw360
    num_views: int = 3  # SUM split: N views of 360/N deg FoV
    pinhole_hfov_deg: float = 120.0  # FoV of the single view, architecture "pinhole"
    fusion: Fusion = "pof"  # POF or an ablation (architecture rho only)
    view_width: int = 128  # pinhole view size fed to the image encoder (px)
    view_height: int = 96
    encoder: Literal["tiny", "resnet101_fpn"] = "tiny"
    encoder_channels: tuple[int, ...] = (16, 32, 64)  # tiny CNN widths per stage
    latent_dim: int = 32  # image / BEV feature width
    matching_dim: int = 8  # neural map and BEV matching features
    depth_min_m: float = 0.5
    depth_max_m: float = 16.0
    num_depth_bins: int = 33  # log-scale bins
    bev_resolution_m: float = 0.5  # = map resolution
    bev_net_layers: int = 2
    map_embed_dim: int = 8  # per raster channel
    map_channels: tuple[int, ...] = (16, 32)  # U-Net widths
    tile_half_size_m: float = 32.0
    num_rotations_train: int = 64
    num_rotations_eval: int = 256
    init_log_temperature: float = math.log(10.0)  # scores * exp(t) before the softmax
    # input normalization: "imagenet" (fixed per-channel statistics) or "frame" (each
    # frame's own per-channel mean and pooled std over all its views: a night frame's
    # p1/p50/p99 of 4/12/40 then spans the range a clean frame's 65/104/190 does)
    image_norm: ImageNorm = "imagenet"

    @property
    def bev_rows(self) -> int:
        """Forward extent of one view's BEV grid, in cells."""
        return round(self.depth_max_m / self.bev_resolution_m)

    @property
    def view_hfov_deg(self) -> float:
        """Horizontal FoV of each image fed to the encoder."""
        if self.architecture == "rho":
            return 360.0 / self.num_views
        if self.architecture == "pinhole":
            return self.pinhole_hfov_deg
        return 2.0 * math.degrees(math.atan(math.pi))  # raw360: f = W / (2 pi), see above

    @property
    def tile_size_px(self) -> int:
        return round(2 * self.tile_half_size_m / self.bev_resolution_m)

    def __post_init__(self) -> None:
        if self.architecture not in ("rho", "pinhole", "raw360"):
            raise ConfigError(f"unknown architecture {self.architecture!r}")
        if self.fusion not in ("pof", "none", "prior_uv", "prior_theta"):
            raise ConfigError(f"unknown fusion {self.fusion!r}")
        if self.architecture == "rho" and self.num_views < 3:
            raise ConfigError("num_views must be >= 3 (each view's FoV < 180 deg)")
        if self.num_rotations_train % 4 or self.num_rotations_eval % 4:
            raise ConfigError(
                "numbers of rotations must be multiples of 4 (num_rotations_train="
                f"{self.num_rotations_train}, num_rotations_eval={self.num_rotations_eval})"
            )
        if not 0 < self.depth_min_m < self.depth_max_m:
            raise ConfigError("need 0 < depth_min_m < depth_max_m")
        if self.encoder not in ("tiny", "resnet101_fpn"):
            raise ConfigError(f"unknown encoder {self.encoder!r}")
        if self.image_norm not in ("imagenet", "frame"):
            raise ConfigError(f"unknown image_norm {self.image_norm!r} (imagenet, frame)")
        check(
            self,
            positive=("depth_max_m", "bev_resolution_m", "tile_half_size_m"),
            non_negative=("bev_net_layers",),
            at_least={
                "num_views": 1,
                "view_width": 8,
                "view_height": 8,
                "latent_dim": 1,
                "matching_dim": 1,
                "num_depth_bins": 2,
                "map_embed_dim": 1,
                "num_rotations_train": 4,
                "num_rotations_eval": 4,
            },
        )
        if not 0.0 < self.pinhole_hfov_deg < 180.0:
            raise ConfigError(
                f"ModelConfig.pinhole_hfov_deg must be in (0, 180), got {self.pinhole_hfov_deg!r}"
            )
        if not math.isfinite(self.init_log_temperature):
            t = self.init_log_temperature
            raise ConfigError(f"ModelConfig.init_log_temperature must be finite, got {t!r}")
        if self.encoder == "tiny":  # a stem and at least one stage (its FPN's top)
            _check_widths(self, "encoder_channels", 2)
        _check_widths(self, "map_channels", 1)
        if self.bev_net_layers > 0 and not _group_norm_ok(self.latent_dim):
            raise ConfigError(
                "ModelConfig.latent_dim must be <= 8 or a multiple of 8 (the BEV net's "
                f"GroupNorm), got {self.latent_dim!r}"
            )


def _group_norm_ok(width: int) -> bool:
    """A width the layers' ``GroupNorm(min(8, width), width)`` accepts."""
    return isinstance(width, int) and width >= 1 and (width <= 8 or width % 8 == 0)


def _check_widths(cfg: ModelConfig, name: str, min_len: int) -> None:
    widths = getattr(cfg, name)
    if len(widths) < min_len or not all(_group_norm_ok(w) for w in widths):
        raise ConfigError(
            f"ModelConfig.{name} must be at least {min_len} channel width(s), each <= 8 or a "
            f"multiple of 8 (GroupNorm), got {widths!r}"
        )


PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {},
    "paper": {
        "encoder": "resnet101_fpn",
        "latent_dim": 128,
        "view_width": 256,
        "view_height": 192,
        "depth_max_m": 32.0,
        "map_channels": (64, 128, 256),
        "map_embed_dim": 16,
        "bev_net_layers": 4,
        "tile_half_size_m": 64.0,
    },
    "orienternet_90": {"architecture": "pinhole", "pinhole_hfov_deg": 90.0, "fusion": "none"},
    "orienternet_120": {"architecture": "pinhole", "pinhole_hfov_deg": 120.0, "fusion": "none"},
    "orienternet_raw360": {"architecture": "raw360", "fusion": "none", "view_width": 256},
}


def make_config(
    preset: str = "tiny",
    overrides: dict[str, Any] | list[str] | None = None,
    base: ModelConfig | None = None,
) -> ModelConfig:
    """A preset (or ``base``, e.g. a warm start's config) with overrides, given as a dict
    or as ``key=value`` strings. Unknown presets or keys raise ConfigError."""
    if base is None:
        if preset not in PRESETS:
            raise ConfigError(f"unknown model preset {preset!r} (known: {', '.join(PRESETS)})")
        base = ModelConfig(name=preset, **PRESETS[preset])
    return override(base, overrides)


def config_to_dict(cfg: ModelConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


# keys renamed since checkpoints were first written (old name -> new name)
_RENAMED = {"mode": "architecture"}


def config_from_dict(d: dict[str, Any]) -> ModelConfig:
    known = {f.name for f in fields(ModelConfig)} | set(_RENAMED)
    unknown = set(d) - known
    if unknown:
        raise ConfigError(f"unknown config keys in checkpoint: {sorted(unknown)}")
    d = {_RENAMED.get(k, k): v for k, v in d.items()}
    vals: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return ModelConfig(**vals)
