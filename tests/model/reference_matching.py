"""The matching's definition (rho_track/model/matching.py, its module docstring) computed
directly, as the reference of the model's matching: every rotation's template sampled with
explicit bilinear weights, and the scores a plain spatial correlation of the map with each
template (``conv2d``), all K rotations alike. No FFT, no rotated quadrants, no flipped or
sparse sampling; gradients by autograd. ``make_templates`` and ``correlate`` take the
arguments of matching.py's, so ``rho_track.model.rho`` can be pointed at them."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor


def rotated_templates(
    f_bev: Tensor,
    valid_bev: Tensor,
    angles_deg: list[float],
    camera_rc: tuple[int, int],
    radius: int,
) -> tuple[Tensor, Tensor]:
    """``T_theta [B,A,C,T,T]`` and ``W_theta [B,A,T,T]`` (T = 2R + 1) of each angle."""
    b, c, hb, wb = f_bev.shape
    m = valid_bev.to(f_bev.dtype)[:, None]
    src = torch.cat([f_bev * m, m], dim=1)  # the masked features and the mask, sampled alike
    offsets = torch.arange(-radius, radius + 1, dtype=f_bev.dtype, device=f_bev.device)
    dv, du = torch.meshgrid(offsets, offsets, indexing="ij")
    theta = torch.deg2rad(torch.tensor(angles_deg, dtype=f_bev.dtype))[:, None, None]
    cos, sin = torch.cos(theta), torch.sin(theta)
    row = camera_rc[0] - (du * sin - dv * cos)  # [A,T,T] the camera's row minus forward
    col = camera_rc[1] + (du * cos + dv * sin)  # the camera's column plus right
    r0, c0 = row.floor(), col.floor()
    out = src.new_zeros(b, c + 1, row.numel())
    for rr, w_r in ((r0, r0 + 1 - row), (r0 + 1, row - r0)):  # the four cells around
        for cc, w_c in ((c0, c0 + 1 - col), (c0 + 1, col - c0)):
            inside = (rr >= 0) & (rr < hb) & (cc >= 0) & (cc < wb)  # zero outside the BEV
            cell = rr.clamp(0, hb - 1).long() * wb + cc.clamp(0, wb - 1).long()
            values = src.flatten(2).index_select(2, cell.flatten())
            out = out + values * (w_r * w_c * inside).flatten()
    out = out.unflatten(2, row.shape).transpose(1, 2)  # B,A,C+1,T,T
    return out[:, :, :c], out[:, :, c]


@dataclass
class ReferenceTemplates:
    feats: Tensor  # [B, K, C, T, T] the templates of the K yaws
    norm: Tensor  # [B, K] their valid cells, sum W_k (>= 1)
    radius: int


def make_templates(
    f_bev: Tensor, valid: Tensor, k: int, rc: tuple[int, int], rad: int, cache: bool = False
) -> ReferenceTemplates:
    """The templates of the K = ``k`` yaws ``i * 360 / K``, i = 0 .. K - 1, the camera at BEV
    cell ``rc``, radius ``rad`` (``cache``: accepted, unused)."""
    feats, weight = rotated_templates(f_bev, valid, [i * 360.0 / k for i in range(k)], rc, rad)
    return ReferenceTemplates(feats, weight.sum(dim=(-2, -1)).clamp_min(1.0), rad)


def correlate(
    f_map: Tensor,
    templates: ReferenceTemplates,
    spectra: list[Tensor] | None = None,
    scale: Tensor | None = None,
) -> Tensor:
    """``scores[b,k,v,u] = sum_{c,dv,du} map[c, v+dv, u+du] T_k[c, R+dv, R+du] / sum W_k``,
    zero outside the map (``conv2d`` with zero padding is that correlation), times
    ``scale``; ``spectra``: accepted, unused."""
    h, w = f_map.shape[-2:]
    rad = templates.radius
    # offsets beyond the map's size put the template pixel off the map for every (v, u)
    ph, pw = min(rad, h - 1), min(rad, w - 1)
    kernels = templates.feats[..., rad - ph : rad + ph + 1, rad - pw : rad + pw + 1]
    # contiguous operands: conv2d's backward on strided ones is some 30x slower on a CPU
    scores = torch.cat(
        [
            F.conv2d(f_map[i : i + 1].contiguous(), kernels[i].contiguous(), padding=(ph, pw))
            for i in range(f_map.shape[0])
        ]
    )
    scores = scores / templates.norm[..., None, None]
    return scores if scale is None else scale * scores
