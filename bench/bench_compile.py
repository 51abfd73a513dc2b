"""Does ``torch.compile`` pay for the ``tiny`` forward on CPU? (issue 12, item 4)

    .venv/bin/python -m bench.bench_compile --repeats 5

The whole forward of the shipped ``tiny`` model (3 views + map tile + both matchings +
POF) on one random frame, eager against ``torch.compile`` (inductor, the default mode),
at K = 64 and K = 256, interleaved in one process after the compiled model's warm-up
calls (compile time reported apart). Prints the medians and the largest difference of
the fused log-probability volume between the two.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bench._common import machine
from rho_track.model.checkpoint import load_checkpoint, shipped_checkpoint


def frame(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    cfg = model.cfg
    g = torch.Generator().manual_seed(0)
    n = model.num_views
    f = 0.5 * cfg.view_width / np.tan(np.radians(cfg.view_hfov_deg) / 2)
    k = torch.tensor(
        [[f, 0, (cfg.view_width - 1) / 2], [0, f, (cfg.view_height - 1) / 2], [0, 0, 1.0]]
    )
    return {
        "views": torch.randint(
            0, 255, (1, n, 3, cfg.view_height, cfg.view_width), dtype=torch.uint8, generator=g
        ),
        "K": k.expand(1, n, 3, 3),
        "map": torch.randint(0, 5, (1, 3, cfg.tile_size_px, cfg.tile_size_px), generator=g),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model = load_checkpoint(shipped_checkpoint())[0].eval()
    data = frame(model)
    print(f"machine: {machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("| K | eager s (median) | compiled s (median) | speed-up | compile s | max abs diff |")
    print("|---|---|---|---|---|---|")
    for k_rot in (64, 256):
        compiled = torch.compile(lambda d, k=k_rot: model(d, num_rotations=k)["log_probs"])
        with torch.no_grad():
            t0 = time.perf_counter()
            ref_c = compiled(data)
            compiled(data)
            t_compile = time.perf_counter() - t0
            ref = model(data, num_rotations=k_rot)["log_probs"]
            times: dict[str, list[float]] = {"eager": [], "compiled": []}
            for _ in range(a.repeats):
                for name in ("eager", "compiled"):
                    t = time.perf_counter()
                    if name == "eager":
                        model(data, num_rotations=k_rot)
                    else:
                        compiled(data)
                    times[name].append(time.perf_counter() - t)
        e, c = (float(np.median(times[n])) for n in ("eager", "compiled"))
        diff = float((ref - ref_c).abs().max())
        print(f"| {k_rot} | {e:.3f} | {c:.3f} | {e / c:.2f}x | {t_compile:.1f} | {diff:.1e} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
