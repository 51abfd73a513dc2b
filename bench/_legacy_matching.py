"""The matching of session 4 (commit 1b4902f), kept verbatim as the baseline of
bench_train_step: templates sampled once per (sample, angle), template spectra by an rfft
and a strided FFT, gradients by autograd through the forward's FFTs. Not used by the
package; rho_track/model/matching.py is the maintained version (the same scores).
``installed(rho_track.model.rho)`` makes the model use it (``make_templates`` and
``correlate`` with this code behind them). ``sample_volume``: the loss's interpolation of
that time (one gather per corner; ``bench_train_step`` swaps it too)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType

import torch
import torch.nn.functional as F
from torch import Tensor

from rho_track.model.matching import (
    _rot,
    default_camera_rc,
    default_template_radius,
    fft_size,
    map_spectra,
)


def rotated_templates(
    f_bev: Tensor,
    valid_bev: Tensor,
    angles_deg: Tensor,
    camera_rc: tuple[float, float],
    radius: int,
) -> tuple[Tensor, Tensor]:
    """Templates ``[B,A,C,T,T]`` and weights ``[B,A,T,T]`` (T = 2R + 1) for ``angles_deg``
    ``[A]`` (shared by the batch) or ``[B, A]`` (one set per sample)."""
    b, c, hb, wb = f_bev.shape
    ang = angles_deg.to(f_bev.dtype)
    if ang.dim() == 1:
        ang = ang.expand(b, -1)
    a = ang.shape[1]
    offs = torch.arange(-radius, radius + 1, dtype=f_bev.dtype, device=f_bev.device)
    dv, du = torch.meshgrid(offs, offs, indexing="ij")  # T,T
    th = torch.deg2rad(ang)[..., None, None]  # B,A,1,1
    cos, sin = torch.cos(th), torch.sin(th)
    right = du * cos + dv * sin
    forward = du * sin - dv * cos
    q = camera_rc[1] + right  # B,A,T,T (BEV column)
    r = camera_rc[0] - forward  # BEV row
    grid = torch.stack(
        [2.0 * q / max(wb - 1, 1) - 1.0, 2.0 * r / max(hb - 1, 1) - 1.0], dim=-1
    )  # B,A,T,T,2
    m = valid_bev.to(f_bev.dtype)[:, None]  # B,1,Hb,Wb
    src = torch.cat([f_bev * m, m], dim=1)  # B,C+1,Hb,Wb
    t = grid.shape[2]
    src = src[:, None].expand(b, a, c + 1, hb, wb).reshape(b * a, c + 1, hb, wb)
    out = F.grid_sample(
        src, grid.reshape(b * a, t, t, 2), mode="bilinear", padding_mode="zeros", align_corners=True
    ).reshape(b, a, c + 1, t, t)
    return out[:, :, :c], out[:, :, c]


def exhaustive_scores(
    f_map: Tensor,
    f_bev: Tensor,
    valid_bev: Tensor,
    num_rotations: int,
    camera_rc: tuple[int, int] | None = None,
    template_radius: int | None = None,
    spectra: list[Tensor] | None = None,
) -> Tensor:
    """Scores ``[B,K,H,W]`` of every camera position (map pixel) and K yaws; see the module
    docstring for the exact definition. ``num_rotations`` must be divisible by 4.
    ``spectra``: ``map_spectra(f_map, fft_size(H, W, R))``, when already computed."""
    if num_rotations % 4 or num_rotations <= 0:
        raise ValueError(f"num_rotations must be a positive multiple of 4, got {num_rotations}")
    b, c, h, w = f_map.shape
    hb, wb = f_bev.shape[-2:]
    rc = camera_rc if camera_rc is not None else default_camera_rc(hb, wb)
    rad = template_radius if template_radius is not None else default_template_radius(hb, wb, rc)
    kq = num_rotations // 4
    angles = torch.arange(kq, device=f_map.device, dtype=f_map.dtype) * (360.0 / num_rotations)
    tmpl, weight = rotated_templates(f_bev, valid_bev, angles, rc, rad)  # B,Kq,C,T,T; B,Kq,T,T
    n = fft_size(h, w, rad)
    nf = n // 2 + 1
    # Correlation with T == convolution with the flipped template: no conjugate needed, and
    # with the map at the origin of an n x n zero canvas the camera-at-(v, u) score lands
    # at (v + R, u + R), without wrap-around as long as n >= H + R.
    maps = spectra if spectra is not None else map_spectra(f_map, n)  # 4 x B,C,n,nf
    if maps[0].shape[-2] != n:
        raise ValueError(f"map spectra of size {maps[0].shape[-2]} given, {n} needed")
    flipped = torch.flip(tmpl, dims=(-2, -1))
    # templates in chunks whose spectra (~16 MB) stay in cache while the 4 quadrants use them
    chunk = max(1, int(16e6 // (b * c * n * nf * 8)))
    quads: list[list[Tensor]] = [[] for _ in range(4)]
    for k0 in range(0, kq, chunk):
        # spectra of the chunk: rfft over the T non-zero rows, then an FFT along the rows
        ts = torch.fft.fft(torch.fft.rfft(flipped[:, k0 : k0 + chunk], n=n, dim=-1), n=n, dim=-2)
        for quad, ms in enumerate(maps):
            # channel reduction as one broadcast product: per-channel slices would each cost
            # a full-size zero gradient in the backward pass
            prod = (ms[:, None] * ts).sum(dim=2)
            hq, wq = f_map.shape[-2:] if quad % 2 == 0 else f_map.shape[-1:-3:-1]
            rows = torch.fft.ifft(prod, dim=-2)[..., rad : rad + hq, :]
            corr = torch.fft.irfft(rows, n=n, dim=-1)[..., rad : rad + wq]  # B,kc,hq,wq
            quads[quad].append(_rot(corr, -quad))
    scores = torch.cat([torch.cat(qs, dim=1) for qs in quads], dim=1)  # B,K,H,W
    norm = weight.sum(dim=(-2, -1)).clamp_min(1.0)  # B,Kq (rotation keeps the sum)
    return scores / norm.repeat(1, 4)[..., None, None]


@dataclass
class LegacyTemplates:
    """What ``make_templates`` keeps for this path: the BEV and the matching's shape (the
    session-4 code samples its templates inside ``exhaustive_scores``)."""

    f_bev: Tensor
    valid: Tensor
    num_rotations: int
    camera_rc: tuple[int, int] | None
    radius: int | None


def make_templates(
    f_bev: Tensor,
    valid_bev: Tensor,
    num_rotations: int,
    camera_rc: tuple[int, int] | None = None,
    template_radius: int | None = None,
    cache: bool = False,
) -> LegacyTemplates:
    return LegacyTemplates(f_bev, valid_bev, num_rotations, camera_rc, template_radius)


def correlate(
    f_map: Tensor,
    t: LegacyTemplates,
    spectra: list[Tensor] | None = None,
    fft_backward: bool | None = None,
    scale: Tensor | None = None,
) -> Tensor:
    rc, rad = t.camera_rc, t.radius
    s = exhaustive_scores(f_map, t.f_bev, t.valid, t.num_rotations, rc, rad, spectra)
    return s if scale is None else scale * s


def sample_volume(vol: Tensor, uvy: Tensor) -> Tensor:
    """Trilinear interpolation of ``vol [B,K,H,W]`` at ``[B,3] (u, v, yaw_deg)`` as of
    session 4: 8 indexing reads, each a volume-sized zero gradient in the backward."""
    b, k, h, w = vol.shape
    u = uvy[:, 0].clamp(0, w - 1)
    v = uvy[:, 1].clamp(0, h - 1)
    kf = torch.remainder(uvy[:, 2], 360.0) * k / 360.0
    u0, v0, k0 = u.floor(), v.floor(), kf.floor()
    fu, fv, fk = u - u0, v - v0, kf - k0
    u0l, v0l, k0l = u0.long(), v0.long(), k0.long() % k
    u1l, v1l, k1l = (u0l + 1).clamp(max=w - 1), (v0l + 1).clamp(max=h - 1), (k0l + 1) % k
    idx = torch.arange(b, device=vol.device)
    acc = torch.zeros(b, dtype=vol.dtype, device=vol.device)
    for kk, wk in ((k0l, 1 - fk), (k1l, fk)):
        for vv, wv in ((v0l, 1 - fv), (v1l, fv)):
            for uu, wu in ((u0l, 1 - fu), (u1l, fu)):
                acc = acc + wk * wv * wu * vol[idx, kk, vv, uu]
    return acc


@contextmanager
def installed(module: ModuleType) -> Iterator[None]:
    """``module`` (``rho_track.model.rho``) matching with this code inside the block."""
    saved = module.make_templates, module.correlate
    module.make_templates, module.correlate = make_templates, correlate  # type: ignore[attr-defined]
    try:
        yield
    finally:
        module.make_templates, module.correlate = saved  # type: ignore[attr-defined]
