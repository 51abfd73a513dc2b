"""Benchmark: exhaustive matching against OrienterNet's published algorithm, direct pose
scoring, and the whole ``tiny`` forward.

    .venv/bin/python -m bench.bench_matching [--repeats 3]

The reference below is reimplemented from the description of OrienterNet's algorithm (not
its code): K/4 templates by bilinear sampling of the BEV at rotated grid points plus exact
90-degree rotations for the other quadrants, the map padded by half the template
(replicate), templates zero-padded to the padded map size, rfft2 of the map and of every
template, a complex einsum over channels with the conjugated template spectrum, irfft2,
crop. Its replicate padding differs from our zero padding only where a template reaches
past the map border, so outputs are compared on the interior where it does not.
"""

from __future__ import annotations

import argparse
import time
from contextlib import nullcontext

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
        t, _ = median_time(lambda: model(data, num_rotations=k_rot), repeats)
    return t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--forward-only", action="store_true", help="only the tiny forward")
    args = ap.parse_args()
    if args.forward_only:
        print(f"machine: {machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads")
        forward_table(args.repeats)
        return
    print(f"machine: {machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(time.strftime("%Y-%m-%d %H:%M"))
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
    forward_table(args.repeats)


def forward_table(repeats: int) -> None:
    """The whole tiny forward with today's matching and with session 4's
    (bench/_legacy_matching.py), alternated in one process."""
    from bench import _legacy_matching
    from rho_track.model import rho

    for k in (64, 256):
        times: dict[str, list[float]] = {"session 4": [], "today": []}
        for _ in range(2):
            for name in ("session 4", "today"):
                with _legacy_matching.installed(rho) if name == "session 4" else nullcontext():
                    times[name].append(tiny_forward(repeats, k))
        old, new = (float(np.median(times[n])) for n in ("session 4", "today"))
        print(
            f"tiny forward (3 views + map + 2 matchings + POF), K={k}: "
            f"{new:.3f} s = {1 / new:.1f} frames/s with today's matching, "
            f"{old:.3f} s = {1 / old:.1f} frames/s with session 4's ({old / new:.2f}x)"
        )


if __name__ == "__main__":
    main()
