"""Image encoders: images ``[B,3,h,w]`` -> features ``[B,latent,h/4,w/4]`` and per-pixel
depth scores ``[B,D,h/4,w/4]`` (D log-scale depth bins, OrienterNet's scale classifier).

- ``TinyEncoder``: a small strided CNN with a top-down (FPN-style) path, for 2-core training.
- ``ResNetFPN``: a ResNet-101-style bottleneck backbone (3, 4, 23, 3 blocks) with an FPN,
  the paper's encoder. Written here (no torchvision dependency); no pretrained weights
  exist on these machines, so it trains from scratch.
Both use GroupNorm, so a batch of one view behaves like a batch of many.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rho_track.model.configs import ModelConfig

STRIDE = 4


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


class _ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
            _gn(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
            _gn(cout),
            nn.ReLU(inplace=True),
        )


class _Heads(nn.Module):
    """Feature and depth-score heads on the stride-4 FPN output."""

    def __init__(self, cin: int, latent: int, bins: int) -> None:
        super().__init__()
        self.feat = nn.Conv2d(cin, latent, 1)
        self.depth = nn.Conv2d(cin, bins, 1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        return self.feat(x), self.depth(x)


class TinyEncoder(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        ch = cfg.encoder_channels
        self.stem = _ConvBlock(3, ch[0], stride=2)  # /2
        self.stages = nn.ModuleList(
            _ConvBlock(ch[i - 1], ch[i], stride=2) for i in range(1, len(ch))
        )  # /4, /8, ...
        self.lateral = nn.ModuleList(nn.Conv2d(c, ch[-1], 1) for c in ch[1:])
        self.heads = _Heads(ch[-1], cfg.latent_dim, cfg.num_depth_bins)

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        x = self.stem(image)
        skips = []
        for stage in self.stages:
            x = stage(x)
            skips.append(x)
        y = self.lateral[-1](skips[-1])
        for i in range(len(skips) - 2, -1, -1):  # top-down to stride 4 (skips[0])
            y = F.interpolate(y, size=skips[i].shape[-2:], mode="bilinear", align_corners=False)
            y = y + self.lateral[i](skips[i])
        return self.heads(F.relu(y))


class _Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int) -> None:
        super().__init__()
        cout = width * self.expansion
        self.body = nn.Sequential(
            nn.Conv2d(cin, width, 1, bias=False),
            _gn(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, stride, 1, bias=False),
            _gn(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, cout, 1, bias=False),
            _gn(cout),
        )
        self.short = (
            nn.Identity()
            if stride == 1 and cin == cout
            else nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout))
        )

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.body(x) + self.short(x))


class ResNetFPN(nn.Module):
    """ResNet-101 layout (bottlenecks 3-4-23-3, widths 64-128-256-512) + FPN to stride 4."""

    blocks = (3, 4, 23, 3)
    widths = (64, 128, 256, 512)

    def __init__(self, cfg: ModelConfig, fpn_dim: int = 128) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, 64, 7, 2, 3, bias=False),
            _gn(64),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        layers: list[nn.Module] = []
        cin = 64
        for i, (n, w) in enumerate(zip(self.blocks, self.widths, strict=True)):
            mods = []
            for j in range(n):
                mods.append(_Bottleneck(cin, w, 2 if (j == 0 and i > 0) else 1))
                cin = w * _Bottleneck.expansion
            layers.append(nn.Sequential(*mods))
        self.layers = nn.ModuleList(layers)
        self.lateral = nn.ModuleList(nn.Conv2d(w * 4, fpn_dim, 1) for w in self.widths)
        self.smooth = nn.Conv2d(fpn_dim, fpn_dim, 3, 1, 1)
        self.heads = _Heads(fpn_dim, cfg.latent_dim, cfg.num_depth_bins)

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        x = self.stem(image)  # /4
        feats = []
        for layer in self.layers:
            x = layer(x)
            feats.append(x)  # /4, /8, /16, /32
        y = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            y = F.interpolate(y, size=feats[i].shape[-2:], mode="bilinear", align_corners=False)
            y = y + self.lateral[i](feats[i])
        return self.heads(F.relu(self.smooth(y)))


def make_image_encoder(cfg: ModelConfig) -> nn.Module:
    return ResNetFPN(cfg) if cfg.encoder == "resnet101_fpn" else TinyEncoder(cfg)


def normalize_image(rgb_uint8: Tensor, mode: str = "imagenet") -> Tensor:
    """``[B, N, 3, h, w]`` uint8 RGB (the N views of B frames) -> float, roughly zero mean
    and unit variance.

    - ``imagenet``: fixed per-channel ImageNet statistics;
    - ``frame``: each frame's own statistics over all its views: per-channel mean, one
      std pooled over the channels (so a colour cast is removed but the channels keep
      their relative contrast), floored at 0.02 so a flat black frame is not blown up
      into pure noise. Exposure and gain then no longer change what the encoder sees.
    """
    x = rgb_uint8.float() / 255.0
    if mode == "frame":
        mean = x.mean(dim=(1, 3, 4), keepdim=True)  # B,1,3,1,1
        std = (x - mean).square().mean(dim=(1, 2, 3, 4), keepdim=True).sqrt()
        return (x - mean) / std.clamp_min(0.02)
    mean = torch.tensor([0.485, 0.456, 0.406], device=x.device).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225], device=x.device).view(3, 1, 1)
    return (x - mean) / std
