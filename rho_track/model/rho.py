"""The RHO model: a Pin-Pan two-branch network (and the OrienterNet baselines).

forward(data) with
    views   [B,N,3,h,w] uint8 RGB (N = num_views for RHO, 1 for the baselines)
    K       [B,N,3,3]   intrinsics of each view
    map     [B,3,H,W]   semantic tile raster (or ``f_map`` [B,M,H,W], a cached neural map)
    log_prior (optional) [B,1|K,H,W] soft log-prior added before the final normalization
returns
    log_probs [B,K,H,W] fused log-probability volume (see matching.py for the axes)
    plus the branch scores, the BEV features and masks, alpha and beta.

Branches share the image encoder, the BEV projection and the BEV net: the panorama branch
matches the SUM-merged BEV, the pinhole branch the front view's BEV (view 0) alone. Given
one view (N = 1: a pinhole frame or a pinhole training sample), a RHO model's volume is its
pinhole branch's alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from rho_track.errors import ConfigError
from rho_track.model.bev import (
    BevNet,
    PolarProjection,
    merge_views,
    merged_radius_cells,
    view_grid_shape,
)
from rho_track.model.configs import ModelConfig
from rho_track.model.image_encoder import make_image_encoder, normalize_image
from rho_track.model.map_encoder import MapEncoder
from rho_track.model.matching import Templates, correlate, fft_size, make_templates, map_spectra
from rho_track.model.pof import Fusion, log_softmax_volume


class RhoModel(nn.Module):
    view_yaws: Tensor  # [N] relative yaw of each view (deg, clockwise)

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.image_encoder = make_image_encoder(cfg)
        self.projection = PolarProjection(cfg)
        self.bev_net = BevNet(cfg)
        self.map_encoder = MapEncoder(cfg)
        self.fusion = Fusion(cfg.fusion)
        self.log_temperature = nn.Parameter(torch.tensor(float(cfg.init_log_temperature)))
        self.radius = merged_radius_cells(cfg)
        self.view_shape = view_grid_shape(cfg)
        n = cfg.num_views if cfg.architecture == "rho" else 1
        self.register_buffer(
            "view_yaws",
            torch.arange(n, dtype=torch.float32) * (360.0 / max(n, 1)),
            persistent=False,
        )

    @property
    def num_views(self) -> int:
        return int(self.view_yaws.numel())

    def encode_views(self, views: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
        """``[B,N,3,h,w]``, ``[B,N,3,3]`` -> BEV features ``[B,N,M,rows,cols]``, masks."""
        b, n = views.shape[:2]
        if views.dtype == torch.uint8:
            views = normalize_image(views, self.cfg.image_norm)
        img = views.flatten(0, 1)
        feats, depth = self.image_encoder(img)
        bev, valid = self.projection(feats, depth, K.flatten(0, 1).to(feats.dtype))
        f_bev = self.bev_net(bev, valid)
        return f_bev.unflatten(0, (b, n)), valid.unflatten(0, (b, n))

    def forward(self, data: dict[str, Tensor], num_rotations: int | None = None) -> dict[str, Any]:
        f_bev, valid = self.encode_views(data["views"], data["K"])
        f_map = data["f_map"] if "f_map" in data else self.map_encoder(data["map"])
        return self.match(f_bev, valid, f_map, num_rotations, data.get("log_prior"))

    def templates(
        self,
        f_bev: Tensor,
        valid: Tensor,
        num_rotations: int | None = None,
        cache: bool = False,
        pinhole_only: bool = False,
    ) -> BranchTemplates:
        """The matching templates of encoded views (``encode_views``) for both branches:
        they depend on the views alone, so a frame matched against several tiles (a tile
        on the GPS fix and one on the filter's prediction, say) samples them once, and
        with ``cache`` (no autograd) transforms them once per FFT size. ``pinhole_only``:
        the pinhole branch's alone (a pinhole frame matched by a RHO model)."""
        k = num_rotations or (
            self.cfg.num_rotations_train if self.training else self.cfg.num_rotations_eval
        )
        rows, cols = self.view_shape
        r = self.radius
        out = BranchTemplates(k)
        pinhole_only = pinhole_only or f_bev.shape[1] == 1  # one view: a pinhole frame
        if pinhole_only or self.cfg.architecture != "rho" or self.cfg.fusion != "none":
            out.pinhole = make_templates(
                f_bev[:, 0], valid[:, 0], k, (rows, cols // 2), r, cache=cache
            )
        if self.cfg.architecture == "rho" and not pinhole_only:
            out.merged, out.merged_valid = merge_views(f_bev, valid, self.view_yaws, r)
            out.pano = make_templates(out.merged, out.merged_valid, k, (r, r), r, cache=cache)
        return out

    def match(
        self,
        f_bev: Tensor,
        valid: Tensor,
        f_map: Tensor,
        num_rotations: int | None = None,
        log_prior: Tensor | None = None,
        templates: BranchTemplates | None = None,
    ) -> dict[str, Any]:
        """Match encoded views (``encode_views``) against a neural map (``map_encoder``):
        the two stages are separate so one frame's views can be matched against several
        tiles; ``templates``: ``self.templates(f_bev, valid, num_rotations)``, made once
        for all of them."""
        if templates is None:
            templates = self.templates(f_bev, valid, num_rotations)
        elif num_rotations and num_rotations != templates.num_rotations:
            raise ConfigError(
                f"templates for K = {templates.num_rotations} given, K = {num_rotations} asked"
            )
        scale = self.log_temperature.exp()
        r = self.radius
        out: dict[str, Any] = {"f_bev": f_bev, "valid_bev": valid, "f_map": f_map}
        # both branches use the same template radius: one set of map spectra serves both
        spectra = map_spectra(f_map, fft_size(f_map.shape[-2], f_map.shape[-1], r))
        if templates.pinhole is not None:
            out["scores_pinhole"] = correlate(f_map, templates.pinhole, spectra, scale=scale)
        if self.cfg.architecture == "rho" and templates.pano is not None:
            s_pano = correlate(f_map, templates.pano, spectra, scale=scale)
            out.update(
                scores_pano=s_pano,
                f_bev_merged=templates.merged,
                valid_bev_merged=templates.merged_valid,
            )
            log_probs = self.fusion(s_pano, out.get("scores_pinhole", s_pano))
            out.update(alpha=self.fusion.alpha, beta=self.fusion.beta)
        else:
            log_probs = log_softmax_volume(out["scores_pinhole"])
        if log_prior is not None:
            log_probs = log_softmax_volume(log_probs + log_prior)
        out["log_probs"] = log_probs
        return out

    def loss(self, out: dict[str, Any], gt_uvy: Tensor) -> Tensor:
        """Mean NLL of the ground-truth poses ``[B,3] (u_px, v_px, yaw_deg)`` in the tile."""
        return -sample_volume(out["log_probs"], gt_uvy).mean()


@dataclass
class BranchTemplates:
    """``RhoModel.templates``: each branch's templates (None: the branch is not used)."""

    num_rotations: int
    pinhole: Templates | None = None
    pano: Templates | None = None
    merged: Tensor | None = None  # the SUM-merged BEV [B,M,2R+1,2R+1] and its mask
    merged_valid: Tensor | None = None


def sample_volume(vol: Tensor, uvy: Tensor) -> Tensor:
    """Trilinear interpolation of ``vol [B,K,H,W]`` at ``[B,3] (u, v, yaw_deg)``, circular in
    yaw, clamped at the tile border. Returns ``[B]``. The 8 corners are read by one
    ``gather``, so the backward fills one zero gradient of the volume, not one per corner
    (8 volume-sized fills were 7 % of a training step)."""
    b, k, h, w = vol.shape
    u = uvy[:, 0].clamp(0, w - 1)
    v = uvy[:, 1].clamp(0, h - 1)
    kf = torch.remainder(uvy[:, 2], 360.0) * k / 360.0
    u0, v0, k0 = u.floor(), v.floor(), kf.floor()
    fu, fv, fk = u - u0, v - v0, kf - k0
    u0l, v0l, k0l = u0.long(), v0.long(), k0.long() % k
    ks = torch.stack([k0l, (k0l + 1) % k], 1)[:, :, None, None]  # B,2,1,1
    vs = torch.stack([v0l, (v0l + 1).clamp(max=h - 1)], 1)[:, None, :, None]  # B,1,2,1
    us = torch.stack([u0l, (u0l + 1).clamp(max=w - 1)], 1)[:, None, None, :]  # B,1,1,2
    wk = torch.stack([1 - fk, fk], 1)[:, :, None, None]
    wv = torch.stack([1 - fv, fv], 1)[:, None, :, None]
    wu = torch.stack([1 - fu, fu], 1)[:, None, None, :]
    idx = ((ks * h + vs) * w + us).reshape(b, 8)
    corners = vol.reshape(b, -1).gather(1, idx)
    return (corners * (wk * wv * wu).reshape(b, 8).to(vol.dtype)).sum(dim=1)


def readout(log_probs: Tensor, window: int = 2) -> Tensor:
    """Pose estimate ``[B,3] (u_px, v_px, yaw_deg)``: the argmax refined by the probability-
    weighted mean in a ``(2 window + 1)^3`` neighbourhood (circular mean in yaw)."""
    b, k, h, w = log_probs.shape
    flat = log_probs.reshape(b, -1).argmax(dim=1)
    k0, rem = flat // (h * w), flat % (h * w)
    v0, u0 = rem // w, rem % w
    off = torch.arange(-window, window + 1, device=log_probs.device)
    out = []
    for i in range(b):
        ks = (k0[i] + off) % k
        vs = (v0[i] + off).clamp(0, h - 1)
        us = (u0[i] + off).clamp(0, w - 1)
        patch = log_probs[i][ks][:, vs][:, :, us]  # (2w+1)^3
        p = torch.exp(patch - patch.max())
        p = p / p.sum()
        uu = (p.sum(dim=(0, 1)) * us.to(p.dtype)).sum()
        vv = (p.sum(dim=(0, 2)) * vs.to(p.dtype)).sum()
        ang = (k0[i] + off).to(p.dtype) * (2 * math.pi / k)
        pk = p.sum(dim=(1, 2))
        yaw = torch.atan2((pk * torch.sin(ang)).sum(), (pk * torch.cos(ang)).sum())
        out.append(torch.stack([uu, vv, torch.remainder(torch.rad2deg(yaw), 360.0)]))
    return torch.stack(out)
