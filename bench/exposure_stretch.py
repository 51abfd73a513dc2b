"""Experiment: a per-image contrast stretch in front of the shipped weights (night).

    .venv/bin/python -m bench.exposure_stretch [--dataset /work/data/helsinki_synth_v1]

Each view's uint8 pixels are mapped from their own 1st..99th percentile to clean frames'
typical 65..190 before the encoder's fixed ImageNet normalization; the single-frame
protocol of ``rho-track evaluate`` (60 val frames, K = 64) with and without it, for clean,
night and under-exposure.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from rho_track.learn import evaluate as ev
from rho_track.metrics import summarize
from rho_track.model import image_encoder, rho
from rho_track.model.checkpoint import load_checkpoint

FIXED = image_encoder.normalize_image


def stretched(img: torch.Tensor, mode: str = "imagenet") -> torch.Tensor:
    x = img.float()
    flat = x.flatten(-3)
    lo = torch.quantile(flat, 0.01, dim=-1)[..., None, None, None]
    hi = torch.quantile(flat, 0.99, dim=-1)[..., None, None, None]
    y = (65.0 + (x - lo) / (hi - lo).clamp_min(1.0) * (190.0 - 65.0)).clamp(0, 255)
    return FIXED(y.round().to(torch.uint8), mode)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="/work/data/helsinki_synth_v1")
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model, blob = load_checkpoint(None)
    temp = float(blob["temperature"])
    try:
        for mode, fn in (("fixed", FIXED), ("stretch", stretched)):
            rho.normalize_image = fn  # type: ignore[assignment]
            for var in ("clean", "night", "ue"):
                est, gt = [], []
                for p in ev.predict(model, args.dataset, "val", var, temp, args.frames, 64):
                    est.append(p.est_xyyaw)
                    gt.append(p.gt_xyyaw)
                s = summarize(np.concatenate(est), np.concatenate(gt))
                keys = ("PR@1m", "PR@3m", "PR@5m", "OR@5deg")
                print(mode, var, {k: round(float(s[k]), 1) for k in keys}, flush=True)
    finally:
        rho.normalize_image = FIXED  # type: ignore[assignment]


if __name__ == "__main__":
    main()
