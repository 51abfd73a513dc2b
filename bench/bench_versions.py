"""Benchmark: this checkout against an earlier one, side by side: ``localize`` frames/s,
the ``tiny`` forward at K = 64 and 256, and one training step (batch 4), each measured in
a fresh process per checkout, the checkouts alternated run by run so that the machine's
load changes hit both.

    git worktree add /tmp/rho-base <commit>
    .venv/bin/python -m bench.bench_versions --baseline /tmp/rho-base [--frames 40]
        [--repeats 3] [--only localize,forward,train] [--out bench/results/versions.json]

The log is the demo's sequence (Helsinki held-out region), rendered once by this
checkout and given to both; the shipped checkpoint of this checkout is given to both, so
only the code differs (the forward runs on random inputs with 2 threads, the issue's
"on 2 cores"; localize and training with 1, as they run). Each process reports the median
of its own repeats (after a warm run); the table gives the median over the runs of each
checkout and every run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._common import machine

HERE = Path(__file__).resolve().parents[1]

# each probe runs inside a checkout (cwd and sys.path[0]) and prints one JSON line
_LOCALIZE = """
import json, sys, statistics, torch
from pathlib import Path
from rho_track.pipeline.localize import LocalizeConfig, Localizer
log, ckpt, out, reps = sys.argv[1], sys.argv[2], Path(sys.argv[3]), int(sys.argv[4])
loc = Localizer("helsinki", LocalizeConfig(threads=1), ckpt or None)  # "": its own shipped one
loc.run(log, out / "warm.mcap")
fps = [loc.run(log, out / f"o{i}.mcap").timings["frames_per_s"] for i in range(reps)]
print(json.dumps({"value": statistics.median(fps), "runs": fps}))
"""

_FORWARD = """
import json, sys, statistics, time, numpy as np, torch
from rho_track.model import RhoModel, make_config
k_rot, reps, threads = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
torch.set_num_threads(threads)
cfg = make_config("tiny")
torch.manual_seed(0)
model = RhoModel(cfg).eval()
n = model.num_views
f = 0.5 * cfg.view_width / np.tan(np.radians(cfg.view_hfov_deg) / 2)
K = torch.tensor([[f, 0, (cfg.view_width - 1) / 2], [0, f, (cfg.view_height - 1) / 2],
                  [0, 0, 1.0]])
data = {"views": torch.randint(0, 255, (1, n, 3, cfg.view_height, cfg.view_width),
                               dtype=torch.uint8),
        "K": K.expand(1, n, 3, 3),
        "map": torch.randint(0, 5, (1, 3, cfg.tile_size_px, cfg.tile_size_px))}
with torch.inference_mode():
    model(data, num_rotations=k_rot)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter(); model(data, num_rotations=k_rot)
        ts.append(time.perf_counter() - t0)
print(json.dumps({"value": 1.0 / statistics.median(ts), "runs": [1.0 / t for t in ts]}))
"""

_TRAIN = """
import json, sys, statistics, time, torch
from bench.bench_train_step import make_batch, train_step
from rho_track.model import RhoModel, make_config
reps = int(sys.argv[1])
torch.set_num_threads(1)
torch.manual_seed(0)
model = RhoModel(make_config("tiny")).train()
batch = make_batch(model, 4)
opt = torch.optim.Adam(model.parameters(), lr=0.0)
train_step(model, opt, batch)
ts = []
for _ in range(reps):
    t0 = time.perf_counter(); train_step(model, opt, batch); ts.append(time.perf_counter() - t0)
print(json.dumps({"value": statistics.median(ts), "runs": ts}))
"""


def probe(checkout: Path, code: str, args: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout), TQDM_DISABLE="1")
    res = subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(checkout)!r})\n{code}", *args],
        cwd=checkout, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if res.returncode != 0:
        raise SystemExit(f"probe failed in {checkout}:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", required=True, help="the earlier checkout (a git worktree)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3, help="runs per checkout")
    ap.add_argument("--only", default="localize,forward,train")
    ap.add_argument("--out", default=None, help="write the results as JSON")
    args = ap.parse_args()
    base = Path(args.baseline).resolve()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=base, text=True,
                          capture_output=True, check=False).stdout.strip()  # fmt: skip
    checkouts = {f"baseline ({head or base})": base, "this checkout": HERE}
    what = args.only.split(",")
    print(f"machine: {machine()}; {time.strftime('%Y-%m-%d %H:%M')}")
    results: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "seq.mcap"
        if "localize" in what:
            from rho_track.pipeline.demo import DemoConfig, render_sequence

            render_sequence(log, DemoConfig(frames=args.frames))
        ckpt = ""  # each checkout's own shipped checkpoint (the file format changes between them)
        probes = {
            "localize frames/s (K = 64, 1 thread)": (_LOCALIZE, [str(log), ckpt, tmp, "2"]),
            "tiny forward frames/s, K = 64, 2 threads": (_FORWARD, ["64", "5", "2"]),
            "tiny forward frames/s, K = 256, 2 threads": (_FORWARD, ["256", "3", "2"]),
            "training step s (batch 4, K = 64)": (_TRAIN, ["4"]),
        }
        keys = {"localize": [0], "forward": [1, 2], "train": [3]}
        chosen = [list(probes)[i] for w in what for i in keys[w]]
        for rep in range(args.repeats):
            for name in chosen:
                code, pargs = probes[name]
                for label, path in checkouts.items():
                    r = probe(path, code, pargs)
                    results.setdefault(name, {}).setdefault(label, []).append(r["value"])
                    print(f"run {rep + 1}: {name}, {label}: {r['value']:.3f}", flush=True)
    print(f"\n| measure | {' | '.join(checkouts)} | ratio |")
    print("|---|---|---|---|")
    table = {}
    for name, per in results.items():
        med = {k: statistics.median(v) for k, v in per.items()}
        old, new = med[next(iter(checkouts))], med["this checkout"]
        ratio = old / new if name.startswith("training") else new / old
        runs = {k: ", ".join(f"{x:.2f}" for x in v) for k, v in per.items()}
        cells = " | ".join(f"{med[k]:.3f} ({runs[k]})" for k in checkouts)
        print(f"| {name} | {cells} | {ratio:.2f}x |")
        table[name] = {"median": med, "runs": per, "speed-up": ratio}
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": machine(), "results": table}, indent=1))


if __name__ == "__main__":
    main()
