"""Exhaustive BEV <-> map matching over all positions and K rotations, and direct scoring
of arbitrary continuous poses.

Definition (stable entry point, docs/ARCHITECTURE.md, Stable entry points). For a BEV grid
``f_bev [B,C,Hb,Wb]`` (row 0 farthest from the camera, columns to the right) with
``valid_bev [B,Hb,Wb]`` and the camera at BEV cell ``camera_rc``, the template of rotation
angle ``theta`` (degrees, clockwise, compass-like) is the BEV rotated about the camera and
resampled on the map's pixel lattice:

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
throughout, and the inverse transform produces only the H output rows that are kept.
The gradient (``_FftCorrelation``) is itself two FFT correlations of the output gradient,
with the template spectra and with the map spectra; the templates of all angles are
sampled from the BEV in one ``grid_sample`` call per sample, only at the template pixels
with a valid BEV cell under them (the others are exactly zero). ``make_templates`` and
``correlate`` split ``exhaustive_scores`` so that one BEV's templates (and, with
``cache``, their spectra) serve several map tiles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from rho_track.errors import ConfigError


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
    flip: bool = False,
) -> tuple[Tensor, Tensor]:
    """Templates ``[B,A,C,T,T]`` and weights ``[B,A,T,T]`` (T = 2R + 1) for ``angles_deg``
    ``[A]`` (shared by the batch) or ``[B, A]`` (one set per sample). ``flip``: both
    flipped along their two last axes (sampled so, at no cost: the FFT path's kernels)."""
    feats, weight = _sample_templates(f_bev, valid_bev, angles_deg, camera_rc, radius, flip)
    return feats.transpose(1, 2), weight


def _sample_templates(
    f_bev: Tensor,
    valid_bev: Tensor,
    angles_deg: Tensor,
    camera_rc: tuple[float, float],
    radius: int,
    flip: bool,
    dense: bool = False,
) -> tuple[Tensor, Tensor]:
    """``rotated_templates`` in the layout ``grid_sample`` writes, channels first:
    ``[B,C,A,T,T]`` (contiguous, and so is the gradient the backward receives).
    ``dense``: sample every template pixel (the reference of the sparse sampling)."""
    b, _, hb, wb = f_bev.shape
    ang = angles_deg.to(f_bev.dtype)
    if ang.dim() == 1:
        ang = ang.expand(b, -1)
    a = ang.shape[1]
    offs = torch.arange(-radius, radius + 1, dtype=f_bev.dtype, device=f_bev.device)
    if flip:
        offs = -offs
    dv, du = torch.meshgrid(offs, offs, indexing="ij")  # T,T
    th = torch.deg2rad(ang)[..., None, None]  # B,A,1,1
    cos, sin = torch.cos(th), torch.sin(th)
    right = du * cos + dv * sin
    forward = du * sin - dv * cos
    q = camera_rc[1] + right  # B,A,T,T (BEV column)
    r = camera_rc[0] - forward  # BEV row
    t = offs.numel()
    # all A templates of a sample in one sampling grid [B, A*T, T]: the BEV is read, and its
    # gradient accumulated, once per sample rather than once per (sample, angle)
    grid = torch.stack(
        [2.0 * q / max(wb - 1, 1) - 1.0, 2.0 * r / max(hb - 1, 1) - 1.0], dim=-1
    ).reshape(b, a * t, t, 2)
    m = valid_bev.to(f_bev.dtype)[:, None]  # B,1,Hb,Wb
    # the mask sampled apart (features and weights in one call would be sliced apart, and
    # each slice's backward fills a zero gradient of the whole output), and first: where
    # its bilinear weight is 0 in every sample, no valid cell is under the template pixel
    # and its features are exactly 0 too (and so is their gradient). Only the others are
    # sampled, a third to a quarter of the square for the tiny model's triangular BEVs.
    weight = F.grid_sample(m, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    x = f_bev * m
    inside = (weight > 0).any(dim=0).reshape(-1)  # [A*T*T]
    idx = inside.nonzero().squeeze(1)
    if dense or idx.numel() > 0.7 * inside.numel():  # mostly inside: the plain sampling
        feats = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    else:
        sparse = grid.reshape(b, 1, -1, 2)[:, :, idx]  # B,1,P,2
        vals = F.grid_sample(x, sparse, mode="bilinear", padding_mode="zeros", align_corners=True)
        feats = x.new_zeros(b, x.shape[1], inside.numel()).index_copy(2, idx, vals[:, :, 0])
    return feats.reshape(b, x.shape[1], a, t, t), weight.reshape(b, a, t, t)


def _rot(x: Tensor, k: int) -> Tensor:
    return torch.rot90(x, k, dims=(-2, -1)) if k % 4 else x


def fft_size(h: int, w: int, radius: int) -> int:
    """FFT size of the correlation of an H x W map with templates of radius R."""
    return _fft_size(max(max(h, w) + radius, 2 * radius + 1))


def map_spectra(f_map: Tensor, n: int) -> list[Tensor]:
    """Real spectra ``4 x [B,C,n,n//2+1]`` of the map rotated by 0, 90, 180, 270 deg
    (anticlockwise): computed once per tile, shared by every template set matched on it."""
    return [torch.fft.rfft2(_rot(f_map, quad), s=(n, n)) for quad in range(4)]


FFT_BACKWARD = True  # the correlation's backward as FFT correlations (False: autograd's)


def _chunk(b: int, c: int, n: int, k: int) -> int:
    """Templates per chunk: their spectra (~16 MB) stay in cache while 4 quadrants use them;
    the ``k`` templates split into chunks of equal size."""
    most = max(1, int(16e6 // (b * c * n * (n // 2 + 1) * 8)))
    return -(-k // -(-k // most))


def _template_spectra(flipped: Tensor, n: int) -> Tensor:
    """``[B,C,k,T,T]`` -> ``[B,C,k,n,n//2+1]``, zero-padded to n x n. (One rfft2: 3.7x
    faster on CPU than an rfft of the T non-zero rows and an FFT along the strided rows.)
    The zero canvas is filled here, so the slice of the templates is copied once."""
    t = flipped.shape[-1]
    canvas = flipped.new_zeros(*flipped.shape[:-2], n, n)
    canvas[..., :t, :t] = flipped
    return torch.fft.rfft2(canvas)


def _irfft2_crop(x: Tensor, n: int, rows: tuple[int, int], cols: tuple[int, int]) -> Tensor:
    """``irfft2(x, s=(n, n))[..., r0:r1, c0:c1]``, with the rows cropped between the two
    passes (the same operations as irfft2's, so the same values to the bit): 2.7x faster
    on CPU, as the column pass transforms only the kept rows and nothing is cloned."""
    inner = torch.fft.ifft(x, dim=-2)[..., rows[0] : rows[1], :]
    return torch.fft.irfft(inner, n=n, dim=-1)[..., cols[0] : cols[1]]


def _channel_dot(ms: Tensor, ts: Tensor) -> Tensor:
    """``sum_c ms[:, c] * ts[:, c]``: map spectra ``[B,C,n,nf]``, template spectra
    ``[B,C,k,n,nf]`` -> ``[B,k,n,nf]``, accumulated channel by channel in place (5x
    faster on CPU than the broadcast product and sum, which write and read back a
    C times larger intermediate)."""
    out = ts[:, 0] * ms[:, 0, None]
    for c in range(1, ts.shape[1]):
        out.addcmul_(ts[:, c], ms[:, c, None])
    return out


def _correlate(
    maps: list[Tensor],
    flipped: Tensor,
    hw: tuple[int, int],
    rad: int,
    keep: list[Tensor] | None = None,
    chunks: list[Tensor] | None = None,
) -> Tensor:
    """Raw scores ``[B,4k,H,W]`` of flipped templates ``[B,C,k,T,T]`` on the map spectra;
    ``keep``: a list the template spectra (per chunk) are appended to, for the backward;
    ``chunks``: those spectra, already computed (``Templates.spectra``)."""
    b, c, kq = flipped.shape[:3]
    n = maps[0].shape[-2]
    chunk = _chunk(b, c, n, kq)
    out = flipped.new_empty(b, 4 * kq, *hw)
    for i, k0 in enumerate(range(0, kq, chunk)):
        k1 = min(kq, k0 + chunk)
        ts = chunks[i] if chunks is not None else _template_spectra(flipped[:, :, k0:k1], n)
        if keep is not None:
            keep.append(ts)
        for quad, ms in enumerate(maps):
            prod = _channel_dot(ms, ts)  # B,kc,n,nf
            hq, wq = hw if quad % 2 == 0 else hw[::-1]
            corr = _irfft2_crop(prod, n, (rad, rad + hq), (rad, rad + wq))
            out[:, quad * kq + k0 : quad * kq + k1] = _rot(corr, -quad)
    return out


class _FftCorrelation(torch.autograd.Function):
    """``_correlate`` with a backward that is itself two FFT correlations.

    Per quadrant q (map M_q = rot90(map, q), flipped template W, both at the origin of an
    n x n canvas, output gradient G_q = rot90(grad, q) placed at offset R):
        grad M_q = irfft2(sum_k G_q^ conj(W_k^))[:H, :W],   rotated back by -q,
        grad W_k = irfft2(sum_q G_q^ conj(M_q^))[:T, :T]    (summed over the quadrants
                                                             before the one inverse FFT).
    No full-size zero gradients of slices, no autograd graph of the spectra."""

    @staticmethod
    def forward(ctx: Any, f_map: Tensor, flipped: Tensor, maps: list[Tensor], rad: int) -> Tensor:
        spectra: list[Tensor] = []
        hw = (int(f_map.shape[-2]), int(f_map.shape[-1]))
        out = _correlate(maps, flipped, hw, rad, spectra)
        # the template spectra are kept (~80 MB per branch at batch 4, K = 64) rather
        # than recomputed by the backward
        ctx.save_for_backward(flipped, *maps, *spectra)
        ctx.rad, ctx.hw = rad, hw
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None, None, None]:
        flipped, *saved = ctx.saved_tensors
        maps, spectra = saved[:4], saved[4:]
        rad, (h, w) = ctx.rad, ctx.hw
        b, c, kq, t = flipped.shape[:4]
        n = maps[0].shape[-2]
        need_map, need_tmpl = ctx.needs_input_grad[:2]
        # conjugates only where they are small: the maps' (once) and the output gradient's
        # spectra (one per template); the map gradient is accumulated conjugated,
        # conj(G^) W^ = conj(G^ conj(W^)), so the template spectra are read as they are
        conj_maps = [m.conj().resolve_conj()[:, :, None] for m in maps] if need_tmpl else []
        g_map_conj = [torch.zeros_like(maps[0]) for _ in range(4)] if need_map else []
        grad_tmpl = flipped.new_empty(flipped.shape) if need_tmpl else None
        chunk = _chunk(b, c, n, kq)
        for i, k0 in enumerate(range(0, kq, chunk)):
            k1 = min(kq, k0 + chunk)
            acc: Tensor | None = None
            for quad in range(4):
                gq = _rot(grad[:, quad * kq + k0 : quad * kq + k1], quad)  # B,kc,hq,wq
                hq, wq = gq.shape[-2:]
                gs = torch.fft.rfft2(F.pad(gq, (rad, n - rad - wq, rad, n - rad - hq)))
                if need_map:
                    gsc = gs.conj().resolve_conj()
                    for j in range(k1 - k0):  # sum over templates, in place
                        g_map_conj[quad].addcmul_(gsc[:, None, j], spectra[i][:, :, j])
                if need_tmpl:
                    if acc is None:
                        acc = gs[:, None] * conj_maps[quad]  # B,C,kc,n,nf
                    else:
                        acc.addcmul_(gs[:, None], conj_maps[quad])
            if grad_tmpl is not None and acc is not None:
                grad_tmpl[:, :, k0:k1] = _irfft2_crop(acc, n, (0, t), (0, t))
        grad_map = None
        if need_map:
            grad_map = sum(
                _rot(_irfft2_crop(gm.conj().resolve_conj(), n, (0, hw[0]), (0, hw[1])), -q)
                for q, gm in enumerate(g_map_conj)
                for hw in [(h, w) if q % 2 == 0 else (w, h)]
            )
        return grad_map, grad_tmpl, None, None  # type: ignore[return-value]


@dataclass
class Templates:
    """The flipped rotated templates of one BEV for K yaws (``make_templates``), which
    depend on the BEV alone: one frame's templates serve every tile it is matched on, and
    without autograd their spectra are computed once per FFT size (``spectra``)."""

    flipped: Tensor  # [B, C, K/4, T, T] the first quadrant's templates, flipped
    norm: Tensor  # [B, K] valid template cells of each yaw (>= 1)
    radius: int  # R, T = 2R + 1
    # keep the spectra for more tiles (``keep``): pays when one frame is matched on
    # several tiles; a single matching is faster without (its chunks stay in cache)
    cache: bool = False
    _spectra: dict[int, list[Tensor]] = field(default_factory=dict, repr=False)

    @property
    def num_rotations(self) -> int:
        return 4 * int(self.flipped.shape[2])

    def spectra(self, n: int) -> list[Tensor] | None:
        """The template spectra at FFT size ``n`` (per chunk of ``_correlate``) if an
        earlier tile of this size computed them."""
        return self._spectra.get(n)

    def keep(self, n: int, chunks: list[Tensor]) -> None:
        """Keep the spectra of a tile of size ``n`` for the next one (only without
        autograd: a graph is never cached)."""
        if self.cache and not (torch.is_grad_enabled() and self.flipped.requires_grad):
            self._spectra[n] = chunks


def make_templates(
    f_bev: Tensor,
    valid_bev: Tensor,
    num_rotations: int,
    camera_rc: tuple[int, int] | None = None,
    template_radius: int | None = None,
    cache: bool = False,
) -> Templates:
    """The templates of ``exhaustive_scores`` for a BEV ``[B,C,Hb,Wb]`` with its mask;
    ``cache``: keep their spectra for the next tile (``Templates.cache``)."""
    if num_rotations % 4 or num_rotations <= 0:
        raise ConfigError(f"num_rotations must be a positive multiple of 4, got {num_rotations}")
    hb, wb = f_bev.shape[-2:]
    rc = camera_rc if camera_rc is not None else default_camera_rc(hb, wb)
    rad = template_radius if template_radius is not None else default_template_radius(hb, wb, rc)
    kq = num_rotations // 4
    angles = torch.arange(kq, device=f_bev.device, dtype=f_bev.dtype) * (360.0 / num_rotations)
    # Correlation with T == convolution with the flipped template: no conjugate needed, and
    # with the map at the origin of an n x n zero canvas the camera-at-(v, u) score lands
    # at (v + R, u + R), without wrap-around as long as n >= H + R.
    flipped, weight = _sample_templates(f_bev, valid_bev, angles, rc, rad, flip=True)
    norm = weight.sum(dim=(-2, -1)).clamp_min(1.0)  # B,Kq (rotation keeps the sum)
    return Templates(flipped, norm.repeat(1, 4), rad, cache)


def correlate(
    f_map: Tensor,
    templates: Templates,
    spectra: list[Tensor] | None = None,
    fft_backward: bool | None = None,
    scale: Tensor | None = None,
) -> Tensor:
    """Scores ``[B,K,H,W]`` of ``templates`` on the map ``[B,C,H,W]``: ``exhaustive_scores``
    with the templates made beforehand (``make_templates``); ``scale`` (a scalar tensor,
    the model's inverse temperature): the scores times it, applied with the
    normalization in one pass over the volume."""
    h, w = f_map.shape[-2:]
    flipped, rad = templates.flipped, templates.radius
    n = fft_size(h, w, rad)
    use_fft = FFT_BACKWARD if fft_backward is None else fft_backward
    grads = torch.is_grad_enabled() and (f_map.requires_grad or flipped.requires_grad)
    if use_fft and grads:
        with torch.no_grad():
            maps = [m.detach() for m in spectra] if spectra is not None else map_spectra(f_map, n)
    else:
        maps = spectra if spectra is not None else map_spectra(f_map, n)  # 4 x B,C,n,nf
    if maps[0].shape[-2] != n:
        raise ConfigError(f"map spectra of size {maps[0].shape[-2]} given, {n} needed")
    if use_fft and grads:
        scores = _FftCorrelation.apply(f_map, flipped, maps, rad)
    elif grads:  # autograd through the forward's FFTs (the reference): spectra not cached
        scores = _correlate(maps, flipped, (h, w), rad)
    else:  # each chunk's spectra computed while the 4 quadrants use them, then kept
        cached = templates.spectra(n)
        fresh: list[Tensor] | None = [] if cached is None and templates.cache else None
        scores = _correlate(maps, flipped, (h, w), rad, keep=fresh, chunks=cached)
        if fresh is not None:
            templates.keep(n, fresh)
    factor = 1.0 / templates.norm if scale is None else scale / templates.norm
    return scores * factor[..., None, None]


def exhaustive_scores(
    f_map: Tensor,
    f_bev: Tensor,
    valid_bev: Tensor,
    num_rotations: int,
    camera_rc: tuple[int, int] | None = None,
    template_radius: int | None = None,
    spectra: list[Tensor] | None = None,
    fft_backward: bool | None = None,
) -> Tensor:
    """Scores ``[B,K,H,W]`` of every camera position (map pixel) and K yaws; see the module
    docstring for the exact definition. ``num_rotations`` must be divisible by 4.
    ``spectra``: ``map_spectra(f_map, fft_size(H, W, R))``, when already computed.
    ``fft_backward``: gradients by ``_FftCorrelation`` (default ``FFT_BACKWARD``) or by
    autograd through the forward's FFTs (the reference)."""
    tmpl = make_templates(f_bev, valid_bev, num_rotations, camera_rc, template_radius)
    return correlate(f_map, tmpl, spectra, fft_backward)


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


__all__ = [
    "Templates",
    "correlate",
    "default_camera_rc",
    "default_template_radius",
    "exhaustive_scores",
    "make_templates",
    "rotated_templates",
    "score_poses",
]
