"""Benchmark: one training step of the ``tiny`` model (forward, loss, backward, Adam) with
the matching's two backward passes (rho_track/model/matching.py, ``FFT_BACKWARD``): the
FFT backward ``_FftCorrelation`` (the default: the gradients as two FFT correlations of
the output gradient) against autograd's backward through the forward's FFTs, side by side
in one process, plus a ``torch.profiler`` table of where the step's time goes.

    .venv/bin/python -m bench.bench_train_step [--batch-size 4] [--repeats 7] [--threads 1]
        [--profile] [--out runs/train_step.json]

The batch has the training data's shapes and types (three 120-degree views of 96 x 128 px,
a 128 x 128 px class raster, K = 64), with random content: step time does not depend on
the pixels. Both paths get the same weights, batch and seed; their losses and gradients
are compared too (they must agree to float32 rounding).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench._common import machine
from rho_track.io_utils import atomic_write_text
from rho_track.model import RhoModel, make_config, matching
from rho_track.model.inputs import views_from_panorama
from rho_track.model.map_encoder import MapEncoder


def make_batch(model: RhoModel, b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    cfg = model.cfg
    views, K = [], []
    for _ in range(b):
        pano = rng.integers(0, 256, (256, 512, 3), dtype=np.uint8)
        v, k = views_from_panorama(pano, cfg)
        views.append(v)
        K.append(k)
    size = round(2 * cfg.tile_half_size_m / cfg.bev_resolution_m)
    enc: MapEncoder = model.map_encoder
    raster = torch.stack(
        [torch.randint(0, e.num_embeddings, (b, size, size)) for e in enc.embeddings], dim=1
    )
    g = torch.Generator().manual_seed(seed)
    gt = torch.cat(
        [torch.rand(b, 2, generator=g) * (size - 1), torch.rand(b, 1, generator=g) * 360], 1
    )
    return {"views": torch.stack(views), "K": torch.stack(K), "map": raster, "gt": gt}


def train_step(model: RhoModel, opt: torch.optim.Optimizer, batch: dict[str, Any]) -> float:
    opt.zero_grad(set_to_none=True)
    out = model({k: batch[k] for k in ("views", "K", "map")})
    loss = model.loss(out, batch["gt"])
    loss.backward()
    opt.step()
    return float(loss.detach())


def use(fft_backward: bool) -> None:
    """Make the model's matching use the FFT backward or autograd's (``FFT_BACKWARD``)."""
    matching.FFT_BACKWARD = fft_backward


def run_path(fft_backward: bool, batch: dict[str, Any], repeats: int) -> dict[str, Any]:
    use(fft_backward)
    torch.manual_seed(0)
    model = RhoModel(make_config("tiny")).train()
    opt = torch.optim.Adam(model.parameters(), lr=0.0)  # lr 0: every repeat sees the same
    # the first step's loss and gradients (for the comparison of the two paths)
    opt.zero_grad(set_to_none=True)
    out = model({k: batch[k] for k in ("views", "K", "map")})
    loss = model.loss(out, batch["gt"])
    loss.backward()
    grads = {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}
    train_step(model, opt, batch)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        train_step(model, opt, batch)
        times.append(time.perf_counter() - t0)
    return {"loss": float(loss.detach()), "grads": grads, "times_s": times}


def profile_table(batch: dict[str, Any], rows: int = 18) -> str:
    from torch.profiler import ProfilerActivity, profile

    torch.manual_seed(0)
    model = RhoModel(make_config("tiny")).train()
    opt = torch.optim.Adam(model.parameters(), lr=0.0)
    train_step(model, opt, batch)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        train_step(model, opt, batch)
    return str(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--profile", action="store_true", help="print a torch.profiler table")
    ap.add_argument("--out", default=None, help="JSON of the results")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = RhoModel(make_config("tiny"))
    batch = make_batch(model, args.batch_size)
    print(f"machine: {machine()}, torch {torch.__version__}, {args.threads} thread(s)")
    res: dict[str, Any] = {}
    default = matching.FFT_BACKWARD
    try:
        if args.profile:
            for fft_backward in (False, True):
                use(fft_backward)
                name = "FFT" if fft_backward else "autograd"
                print(f"\n## profile, {name} backward of the matching\n")
                print(profile_table(batch))
        # interleave the two paths' repeats in blocks so load changes hit both alike
        for fft_backward in (False, True, False, True):
            r = run_path(fft_backward, batch, max(1, args.repeats // 2 + (args.repeats % 2)))
            key = "fft_backward" if fft_backward else "autograd"
            if key in res:
                res[key]["times_s"] += r["times_s"]
            else:
                res[key] = r
    finally:
        use(default)
    a, f = res["autograd"], res["fft_backward"]
    # the whole gradient's relative L2 difference (single scalars whose gradient is a sum of
    # a million cancelling terms, like the fusion's beta, differ more, by float32 rounding)
    dg = sum(float((f["grads"][n] - g).pow(2).sum()) for n, g in a["grads"].items())
    gg = sum(float(g.pow(2).sum()) for g in a["grads"].values())
    worst = (dg / gg) ** 0.5
    ma, mf = statistics.median(a["times_s"]), statistics.median(f["times_s"])
    print(f"\nbatch {args.batch_size}, K = 64, {len(a['times_s'])} steps each (median):")
    print(f"  autograd backward: {ma:.3f} s/step")
    print(f"  FFT backward:      {mf:.3f} s/step  ({ma / mf:.2f}x)")
    print(
        f"  loss {a['loss']:.6f} vs {f['loss']:.6f}; relative L2 difference of the "
        f"gradients {worst:.2e}"
    )
    if args.out:
        summary = {
            "date": time.strftime("%Y-%m-%d %H:%M"),
            "machine": machine(),
            "torch": torch.__version__,
            "threads": args.threads,
            "batch_size": args.batch_size,
            "autograd_backward_s": a["times_s"],
            "fft_backward_s": f["times_s"],
            "median_autograd_backward_s": ma,
            "median_fft_backward_s": mf,
            "speedup": ma / mf,
            "relative_l2_grad_diff": worst,
        }
        atomic_write_text(Path(args.out), json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
