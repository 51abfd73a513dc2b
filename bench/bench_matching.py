"""Benchmark: exhaustive matching against OrienterNet's published algorithm, direct pose
scoring, the matching's gradient (FFT backward vs autograd's), and the whole ``tiny``
forward.

    .venv/bin/python -m bench.bench_matching [--repeats 3] [--forward-only] [--backward-only]

The reference below is reimplemented from the description of OrienterNet's algorithm (not
its code): K/4 templates by bilinear sampling of the BEV at rotated grid points plus exact
90-degree rotations for the other quadrants, the map padded by half the template
(replicate), templates zero-padded to the padded map size, rfft2 of the map and of every
template, a complex einsum over channels with the conjugated template spectrum, irfft2,
crop. Its replicate padding differs from our zero padding only where a template reaches
past the map border, so outputs are compared on the interior where it does not.

The gradient table times ``exhaustive_scores`` forward + backward at the training shapes
of the ``tiny`` model (batch 4, K = 64, a 128 x 128 map; the pinhole branch's 32 x 113
BEV and the panorama branch's 129 x 129 one, template radius 64) with
``fft_backward=True`` (``_FftCorrelation``, the default ``FFT_BACKWARD``) and
``fft_backward=False`` (autograd through the forward's FFTs), alternated, and compares
their gradients. Inference (the tiny forward) runs no backward, so it has no such choice.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from bench._common import machine, median_time
from rho_track.model import RhoModel, make_config
from rho_track.model.matching import exhaustive_scores, rotated_templates, score_poses


def reference_scores(f_map, f_bev, valid, k_rot):
    h, w = f_map.shape[-2:]
    hb, wb = f_bev.shape[-2:]
    rc = (hb, wb // 2)
    rad = max(hb, wb // 2)
    kq = k_rot // 4
    ang = torch.arange(kq, dtype=f_map.dtype) * (360.0 / k_rot)
    t, wt = rotated_templates(f_bev, valid, ang, rc, rad)  # B,Kq,C,T,T
    t = torch.cat([torch.rot90(t, -q, dims=(-2, -1)) for q in range(4)], dim=1)  # B,K,C,T,T
    wsum = wt.sum(dim=(-2, -1)).repeat(1, 4)
    size = t.shape[-1]
    p = size // 2
    m = F.pad(f_map, (p, p, p, p), mode="replicate")
    hp, wp = m.shape[-2:]
    t = F.pad(t, (0, wp - size, 0, hp - size))
    fm = torch.fft.rfft2(m)
    ft = torch.fft.rfft2(t)
    prod = torch.einsum("bchw,bkchw->bkhw", fm, ft.conj())
    corr = torch.fft.irfft2(prod, s=(hp, wp))[..., :h, :w]
    return corr / wsum[..., None, None]


def compare(h, hb, wb, k_rot, repeats):
    g = torch.Generator().manual_seed(0)
    fm = torch.randn(1, 8, h, h, generator=g)
    fb = torch.randn(1, 8, hb, wb, generator=g)
    valid = torch.rand(1, hb, wb, generator=g) > 0.2
    with torch.no_grad():
        ours = exhaustive_scores(fm, fb, valid, k_rot)
        ref = reference_scores(fm, fb, valid, k_rot)
        rad = max(hb, wb // 2)
        inner = (slice(None), slice(None), slice(rad, h - rad), slice(rad, h - rad))
        rel = float((ours[inner] - ref[inner]).abs().max() / ref[inner].abs().max())
        t_ref, _ = median_time(lambda: reference_scores(fm, fb, valid, k_rot), repeats)
        t_ours, _ = median_time(lambda: exhaustive_scores(fm, fb, valid, k_rot), repeats)
    return t_ref, t_ours, rel


def pose_scoring(h, hb, wb, k_rot, repeats):
    g = torch.Generator().manual_seed(1)
    fm = torch.randn(1, 8, h, h, generator=g)
    fb = torch.randn(1, 8, hb, wb, generator=g)
    valid = torch.ones(1, hb, wb, dtype=torch.bool)
    rng = np.random.default_rng(0)
    out = {}
    with torch.no_grad():
        t_vol, _ = median_time(lambda: exhaustive_scores(fm, fb, valid, k_rot), repeats)
        for n in (100, 1000, 10000):
            poses = torch.tensor(
                np.column_stack(
                    [rng.uniform(0, h - 1, n), rng.uniform(0, h - 1, n), rng.uniform(0, 360, n)]
                ),
                dtype=torch.float32,
            )[None]
            out[n], _ = median_time(
                lambda p=poses: score_poses(fm, fb, valid, p), max(1, repeats - 1)
            )
    per_pose = out[10000] / 10000
    return t_vol, out, t_vol / per_pose


def gradient_ab(hb, wb, camera_rc, radius, repeats, b=4, k_rot=64, h=128):
    """Forward + backward of ``exhaustive_scores`` (gradients of the map and the BEV) with
    the FFT backward and with autograd's: median seconds of each (2 alternated rounds of
    ``repeats`` after one warm-up each) and the gradients' largest relative L2 difference."""
    g = torch.Generator().manual_seed(2)
    fm = torch.randn(b, 8, h, h, generator=g)
    fb = torch.randn(b, 8, hb, wb, generator=g)
    valid = torch.rand(b, hb, wb, generator=g) > 0.2
    cot = torch.randn(b, k_rot, h, h, generator=g)

    def step(fft_backward: bool) -> tuple[torch.Tensor, torch.Tensor]:
        m, f = fm.clone().requires_grad_(), fb.clone().requires_grad_()
        s = exhaustive_scores(m, f, valid, k_rot, camera_rc, radius, fft_backward=fft_backward)
        (s * cot).sum().backward()
        assert m.grad is not None and f.grad is not None
        return m.grad, f.grad

    grads = {mode: step(mode) for mode in (True, False)}  # also the warm-up
    rel = max(
        float((a - c).norm() / c.norm()) for a, c in zip(grads[True], grads[False], strict=True)
    )
    times: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(2):
        for mode in (True, False):
            times[mode] += median_time(lambda m=mode: step(m), repeats)[1]
    return float(np.median(times[True])), float(np.median(times[False])), rel


def backward_table(repeats: int) -> None:
    print(
        "\nmatching forward + backward at the tiny model's training shapes "
        "(batch 4, K = 64, map 128 x 128, radius 64):"
    )
    print("| branch | BEV | FFT backward s | autograd backward s | speed-up | max rel L2 diff |")
    print("|---|---|---|---|---|---|")
    for name, hb, wb, rc in [("pinhole", 32, 113, (32, 56)), ("panorama", 129, 129, (64, 64))]:
        t_fft, t_auto, rel = gradient_ab(hb, wb, rc, 64, repeats)
        print(
            f"| {name} | {hb}x{wb} | {t_fft:.3f} | {t_auto:.3f} | {t_auto / t_fft:.2f}x | "
            f"{rel:.1e} |"
        )


def tiny_forward(repeats, k_rot):
    cfg = make_config("tiny")
    torch.manual_seed(0)
    model = RhoModel(cfg).eval()
    n = model.num_views
    f = 0.5 * cfg.view_width / np.tan(np.radians(cfg.view_hfov_deg) / 2)
    K = torch.tensor(
        [[f, 0, (cfg.view_width - 1) / 2], [0, f, (cfg.view_height - 1) / 2], [0, 0, 1.0]]
    )
    data = {
        "views": torch.randint(
            0, 255, (1, n, 3, cfg.view_height, cfg.view_width), dtype=torch.uint8
        ),
        "K": K.expand(1, n, 3, 3),
        "map": torch.randint(0, 5, (1, 3, cfg.tile_size_px, cfg.tile_size_px)),
    }
    with torch.no_grad():
        model(data, num_rotations=k_rot)  # warm-up
        t, _ = median_time(lambda: model(data, num_rotations=k_rot), repeats)
    return t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--forward-only", action="store_true", help="only the tiny forward")
    ap.add_argument(
        "--backward-only",
        action="store_true",
        help="only the matching's gradient, FFT backward vs autograd backward",
    )
    args = ap.parse_args()
    print(f"machine: {machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(time.strftime("%Y-%m-%d %H:%M"))
    if args.forward_only or args.backward_only:
        if args.backward_only:
            backward_table(args.repeats)
        if args.forward_only:
            forward_table(args.repeats)
        return
    print("| map | BEV | K | reference s | ours s | speed-up | max rel diff (interior) |")
    print("|---|---|---|---|---|---|---|")
    for h, hb, wb, k in [
        (256, 64, 129, 256),
        (256, 64, 129, 64),
        (128, 32, 65, 256),
        (128, 32, 65, 64),
    ]:
        t_ref, t_ours, rel = compare(h, hb, wb, k, args.repeats)
        print(
            f"| {h} | {hb}x{wb} | {k} | {t_ref:.3f} | {t_ours:.3f} | "
            f"{t_ref / t_ours:.1f}x | {rel:.1e} |"
        )
    t_vol, per_n, cross = pose_scoring(256, 64, 129, 256, args.repeats)
    print(
        f"score_poses at 256/64x129: N=100 {per_n[100]:.3f} s, N=1000 {per_n[1000]:.3f} s, "
        f"N=10000 {per_n[10000]:.3f} s; exhaustive K=256 volume {t_vol:.3f} s "
        f"({256 * 256 * 256:,} poses); crossover N ~ {cross:,.0f}"
    )
    backward_table(args.repeats)
    forward_table(args.repeats)


def forward_table(repeats: int) -> None:
    """The whole tiny forward (no autograd: the same code whichever backward is chosen)."""
    for k in (64, 256):
        t = tiny_forward(repeats, k)
        print(
            f"tiny forward (3 views + map + 2 matchings + POF), K={k}: "
            f"{t:.3f} s = {1 / t:.1f} frames/s"
        )


if __name__ == "__main__":
    main()
