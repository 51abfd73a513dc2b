"""Map encoder: the 3-channel semantic raster -> neural map ``[B, matching_dim, H, W]``.

Each raster channel (areas, ways, nodes) has its own class embedding (index 0 = empty);
the concatenated embeddings go through a U-Net (VGG-style double convolutions per level)
and a 1x1 projection to unit-length matching features. It never sees the image, so a
tile's neural map can be computed once and cached (``MapEncoder.encode`` is pure).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rho_track.model.configs import ModelConfig
from rho_track.osm.classes import AREAS, NODES, WAYS


def _double_conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, 1, 1, bias=False),
        nn.GroupNorm(min(8, cout), cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
        nn.GroupNorm(min(8, cout), cout),
        nn.ReLU(inplace=True),
    )


class MapEncoder(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        e = cfg.map_embed_dim
        self.embeddings = nn.ModuleList(
            nn.Embedding(len(names) + 1, e) for names in (AREAS, WAYS, NODES)
        )
        ch = cfg.map_channels
        self.down = nn.ModuleList()
        cin = 3 * e
        for c in ch:
            self.down.append(_double_conv(cin, c))
            cin = c
        self.up = nn.ModuleList(_double_conv(ch[i + 1] + ch[i], ch[i]) for i in range(len(ch) - 1))
        self.out = nn.Conv2d(ch[0], cfg.matching_dim, 1)

    def forward(self, raster: Tensor) -> Tensor:
        """raster ``[B,3,H,W]`` integer class values -> ``[B,M,H,W]`` unit features."""
        x = torch.cat(
            [emb(raster[:, i].long()).permute(0, 3, 1, 2) for i, emb in enumerate(self.embeddings)],
            dim=1,
        )
        skips = []
        for i, block in enumerate(self.down):
            if i > 0:
                x = F.max_pool2d(x, 2, ceil_mode=True)
            x = block(x)
            skips.append(x)
        for i in range(len(self.up) - 1, -1, -1):
            x = F.interpolate(x, size=skips[i].shape[-2:], mode="bilinear", align_corners=False)
            x = self.up[i](torch.cat([x, skips[i]], dim=1))
        return F.normalize(self.out(x), dim=1)

    @torch.no_grad()
    def encode(self, raster: Tensor) -> Tensor:
        """Inference helper for caching a tile's neural map."""
        return self.forward(raster)
