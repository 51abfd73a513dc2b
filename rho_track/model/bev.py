"""Bird's-eye view: polar projection of image features, the BEV net, and the SUM merge.

View BEV grid (one pinhole view): ``rows x cols`` cells of ``res`` metres, north-up in the
view's own frame: row 0 is the farthest (forward z = rows * res), the camera sits at cell
``(rows, cols // 2)`` just below the last row, so cell (r, c) is at forward
``z = (rows - r) * res`` and right ``x = (c - cols // 2) * res``. A cell is valid when
``depth_min <= z <= depth_max`` and its ray falls inside the image (the view's FoV): a
pinhole view's BEV is an isosceles triangle with the FoV as apex angle.

Polar projection (OrienterNet's): each image pixel spreads its feature over D log-scale
depth bins with its predicted depth distribution (softmax over bins, per pixel), and each
(depth bin, column) cell of the polar grid is the average of the column's pixels weighted
by their probability of lying at that depth (normalized per sample and cell, never across
the batch). The Cartesian BEV samples the polar grid bilinearly at each cell's
(column, depth bin).

SUM merge: view i at relative yaw psi_i = i * 360 / N is rotated by psi_i clockwise about
the camera into one square grid of ``2R + 1`` cells centred on the camera (R = the farthest
valid cell's distance). Each merged cell is the average of the views that cover it,
weighted by their bilinearly resampled masks (views only meet along their triangle edges,
where the weights split); a cell no view covers is zero and invalid. With three 120-degree
views the merged region is the equilateral triangle of inradius depth_max around the camera.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rho_track.model.configs import ModelConfig
from rho_track.model.image_encoder import STRIDE
from rho_track.model.matching import rotated_templates


def view_grid_shape(cfg: ModelConfig) -> tuple[int, int]:
    """(rows, cols) of one view's BEV grid: depth_max forward, the FoV's width at it."""
    rows = cfg.bev_rows
    half = min(math.tan(math.radians(cfg.view_hfov_deg) / 2.0), 8.0) * rows
    return rows, 2 * math.ceil(half - 1e-9) + 1


def view_radius_cells(cfg: ModelConfig) -> int:
    """Distance (cells) from the camera to the farthest cell of a view's BEV grid."""
    rows, cols = view_grid_shape(cfg)
    return math.ceil(math.hypot(rows, cols // 2) - 1e-9)


def merged_radius_cells(cfg: ModelConfig) -> int:
    """Half-size of the merged panoramic BEV: the farthest valid cell of any view
    (depth_max / cos(FoV / 2), the corners of the triangles)."""
    half_fov = math.radians(cfg.view_hfov_deg) / 2.0
    return min(math.ceil(cfg.bev_rows / math.cos(half_fov) - 1e-9), view_radius_cells(cfg))


class PolarProjection(nn.Module):
    """Image features + depth scores -> view BEV features and validity."""

    z: Tensor  # [rows, cols] forward distance of each cell (m)
    x: Tensor  # [rows, cols] rightward offset of each cell (m)

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        rows, cols = view_grid_shape(cfg)
        res = cfg.bev_resolution_m
        r = torch.arange(rows, dtype=torch.float32)
        c = torch.arange(cols, dtype=torch.float32)
        rr, cc = torch.meshgrid(r, c, indexing="ij")
        self.register_buffer("z", (rows - rr) * res, persistent=False)  # rows,cols (m)
        self.register_buffer("x", (cc - cols // 2) * res, persistent=False)
        self.log_zmin = math.log(cfg.depth_min_m)
        self.log_zmax = math.log(cfg.depth_max_m)

    def forward(self, feats: Tensor, depth_scores: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
        """feats ``[B,C,h,w]``, depth_scores ``[B,D,h,w]``, K ``[B,3,3]`` of the input image
        -> BEV ``[B,C,rows,cols]`` and valid ``[B,rows,cols]`` (bool)."""
        _b, _c, _h, w = feats.shape
        d = depth_scores.shape[1]
        prob = torch.softmax(depth_scores, dim=1)  # B,D,h,w: per pixel over depth
        polar = torch.einsum("bdhw,bchw->bcdw", prob, feats)
        polar = polar / (prob.sum(dim=2)[:, None] + 1e-6)  # B,C,D,w: weighted column mean
        # feature-map intrinsics (stride 4, pixel centres at integers)
        f = K[:, 0, 0] / STRIDE
        cx = (K[:, 0, 2] + 0.5) / STRIDE - 0.5
        z, x = self.z[None], self.x[None]
        u = f[:, None, None] * x / z + cx[:, None, None]  # B,rows,cols (feature column)
        logz = torch.log(z.clamp_min(1e-3))
        di = (logz - self.log_zmin) / (self.log_zmax - self.log_zmin) * (d - 1)
        di = di.expand_as(u)
        valid = (z >= self.cfg.depth_min_m - 1e-6) & (z <= self.cfg.depth_max_m + 1e-6)
        # one cell of slack beyond the FoV edge (border-replicated features) so that
        # neighbouring views overlap along their seams and the SUM merge has no cracks
        res = self.cfg.bev_resolution_m
        x_lo = (-0.5 - cx[:, None, None]) / f[:, None, None] * z - res
        x_hi = (w - 0.5 - cx[:, None, None]) / f[:, None, None] * z + res
        valid = valid & (x >= x_lo) & (x <= x_hi)
        grid = torch.stack([2.0 * u / max(w - 1, 1) - 1.0, 2.0 * di / max(d - 1, 1) - 1.0], -1)
        bev = F.grid_sample(polar, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return bev * valid[:, None], valid


class BevNet(nn.Module):
    """A few residual convolutions on the BEV, then matching features and a confidence."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.latent_dim
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.Conv2d(c, c, 3, 1, 1, bias=False),
                nn.GroupNorm(min(8, c), c),
                nn.ReLU(inplace=True),
                nn.Conv2d(c, c, 3, 1, 1),
            )
            for _ in range(cfg.bev_net_layers)
        )
        self.out = nn.Conv2d(c, cfg.matching_dim + 1, 1)

    def forward(self, bev: Tensor, valid: Tensor) -> Tensor:
        """``[B,C,rows,cols]`` -> matching features ``[B,M,rows,cols]``, unit length where
        valid, scaled by the confidence in (0, 1), zero where invalid."""
        x = bev
        m = valid[:, None].to(bev.dtype)
        for blk in self.blocks:
            x = F.relu(x + blk(x)) * m
        y = self.out(x)
        feat = F.normalize(y[:, :-1], dim=1)
        conf = torch.sigmoid(y[:, -1:])
        return feat * conf * m


def merge_views(
    view_bevs: Tensor, view_valid: Tensor, yaws_deg: Tensor, radius: int
) -> tuple[Tensor, Tensor]:
    """SUM merge: ``[B,N,C,rows,cols]`` view BEVs and ``[B,N,rows,cols]`` masks at relative
    yaws ``[N]`` -> panoramic BEV ``[B,C,2R+1,2R+1]`` (camera at the centre) and mask."""
    _b, n, _c, rows, cols = view_bevs.shape
    acc = None
    wsum = None
    for i in range(n):
        t, w = rotated_templates(
            view_bevs[:, i], view_valid[:, i], yaws_deg[i : i + 1], (rows, cols // 2), radius
        )
        acc = t[:, 0] if acc is None else acc + t[:, 0]
        wsum = w[:, 0] if wsum is None else wsum + w[:, 0]
    assert acc is not None and wsum is not None
    valid = wsum >= 0.5
    merged = acc / wsum.clamp_min(1e-6)[:, None] * valid[:, None]
    return merged, valid
