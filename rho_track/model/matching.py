"""Exhaustive BEV <-> map matching over all positions and K rotations, and direct scoring
of arbitrary continuous poses.

Definition (stable entry point, DESIGN.md section 9). For a BEV grid ``f_bev [B,C,Hb,Wb]``
(row 0 farthest from the camera, columns to the right) with ``valid_bev [B,Hb,Wb]`` and the
camera at BEV cell ``camera_rc``, the template of rotation angle ``theta`` (degrees,
clockwise, compass-like) is the BEV rotated about the camera and resampled on the map's
pixel lattice:

    T_theta[c, R + dv, R + du] = bilinear(f_bev * valid)[c, r, q]
    W_theta[R + dv, R + du]     = bilinear(valid)[r, q]
    with right = du cos(theta) + dv sin(theta), forward = du sin(theta) - dv cos(theta),
         q = col_cam + right, r = row_cam - forward           (zero outside the BEV grid)

for map-pixel offsets ``du, dv`` in [-R, R] (R: the template radius). Then

    scores[b, k, v, u] = sum_{c,dv,du} map[c, v + dv, u + du] T_k[c, R+dv, R+du] / sum W_k

with theta_k = k * 360 / K and zero padding outside the map: the mean over valid BEV cells
of the dot product between the rotated BEV and the map under it, for the camera at map
pixel (u, v) heading theta_k (v south, u east, so theta_k is the compass yaw).

The FFT path computes only the K/4 templates of the first quadrant; a template rotated by
a further 90 deg is an exact ``rot90`` of one of them, so the other quadrants come from
correlating the same template spectra with the map rotated by -90, -180, -270 deg and
rotating the results back (exact, no resampling). The map is zero-padded by R on one side
only (a circular correlation of size H + R is enough for H outputs), real FFTs are used
throughout, the template transform skips its all-zero rows, and the inverse transform
produces only the H output rows that are kept.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ..errors import ConfigError


def default_camera_rc(hb: int, wb: int) -> tuple[int, int]:
    """Camera cell of a pinhole BEV: just below the centre of the last row."""
    return hb, wb // 2


def default_template_radius(hb: int, wb: int, camera_rc: tuple[int, int]) -> int:
    """Half-size of the square template: the farthest grid row or column from the camera."""
    r, c = camera_rc
    return int(max(r, hb - 1 - r, c, wb - 1 - c, 1))


def _fft_size(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n (fast sizes for pocketfft)."""
    best = 1 << (n - 1).bit_length()
    f5 = 1
    while f5 < 2 * n:
        f35 = f5
        while f35 < 2 * n:
            m = f35
            while m < n:
                m *= 2
            best = min(best, m)
            f35 *= 3
        f5 *= 5
    return best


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


def _rot(x: Tensor, k: int) -> Tensor:
    return torch.rot90(x, k, dims=(-2, -1)) if k % 4 else x


def fft_size(h: int, w: int, radius: int) -> int:
    """FFT size of the correlation of an H x W map with templates of radius R."""
    return _fft_size(max(max(h, w) + radius, 2 * radius + 1))


def map_spectra(f_map: Tensor, n: int) -> list[Tensor]:
    """Real spectra ``4 x [B,C,n,n//2+1]`` of the map rotated by 0, 90, 180, 270 deg
    (anticlockwise): computed once per tile, shared by every template set matched on it."""
    return [torch.fft.rfft2(_rot(f_map, quad), s=(n, n)) for quad in range(4)]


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
        raise ConfigError(f"num_rotations must be a positive multiple of 4, got {num_rotations}")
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
        raise ConfigError(f"map spectra of size {maps[0].shape[-2]} given, {n} needed")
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


def score_poses(
    f_map: Tensor,
    f_bev: Tensor,
    valid_bev: Tensor,
    poses: Tensor,
    camera_rc: tuple[int, int] | None = None,
    template_radius: int | None = None,
    chunk: int = 256,
) -> Tensor:
    """Scores ``[B,N]`` of continuous poses ``[B,N,3] (u_px, v_px, yaw_deg)`` in map pixel
    coordinates: the same quantity as ``exhaustive_scores`` (equal to it at grid poses),
    with the map sampled bilinearly at fractional positions."""
    b, c, h, w = f_map.shape
    hb, wb = f_bev.shape[-2:]
    rc = camera_rc if camera_rc is not None else default_camera_rc(hb, wb)
    rad = template_radius if template_radius is not None else default_template_radius(hb, wb, rc)
    offs = torch.arange(-rad, rad + 1, dtype=f_map.dtype, device=f_map.device)
    dv, du = torch.meshgrid(offs, offs, indexing="ij")
    out = []
    for s in range(0, poses.shape[1], chunk):
        p = poses[:, s : s + chunk].to(f_map.dtype)  # B,n,3
        n = p.shape[1]
        tmpl, weight = rotated_templates(f_bev, valid_bev, p[..., 2], rc, rad)  # B,n,C,T,T
        uu = p[..., 0, None, None] + du  # B,n,T,T
        vv = p[..., 1, None, None] + dv
        grid = torch.stack([2.0 * uu / max(w - 1, 1) - 1.0, 2.0 * vv / max(h - 1, 1) - 1.0], -1)
        t = grid.shape[2]
        sampled = F.grid_sample(
            f_map, grid.reshape(b, n * t, t, 2), mode="bilinear", align_corners=True
        ).reshape(b, c, n, t, t)
        dot = torch.einsum("bcnyx,bncyx->bn", sampled, tmpl)
        out.append(dot / weight.sum(dim=(-2, -1)).clamp_min(1.0))
    return torch.cat(out, dim=1)


def yaw_bins_deg(num_rotations: int) -> list[float]:
    """Compass yaw of each rotation index of a volume."""
    return [k * 360.0 / num_rotations for k in range(num_rotations)]


def rotation_index(yaw_deg: float, num_rotations: int) -> float:
    """Continuous rotation index of a compass yaw, in [0, K)."""
    return (yaw_deg % 360.0) * num_rotations / 360.0 % num_rotations


__all__ = [
    "default_camera_rc",
    "default_template_radius",
    "exhaustive_scores",
    "rotated_templates",
    "rotation_index",
    "score_poses",
    "yaw_bins_deg",
]
