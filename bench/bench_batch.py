"""Benchmark: a batch of rendered logs through ``localize`` with ``--workers 2`` (local
processes) against ``--engine ray`` (two Ray actors on a local Ray), throughput and
results; and both against one-by-one runs, bit for bit.

    .venv/bin/python -m bench.bench_batch [--logs 8] [--frames 24] [--repeats 2]
        [--out bench/results/batch.json]

The logs are the demo's held-out sequences 100, 101, ... (512 x 256 panoramas), each
``--frames`` long. Each engine runs ``--repeats`` times, interleaved (local, ray, local,
ray, ...), each run from a cold start as a user runs it: processes spawned or Ray started,
the model loaded per worker, all logs localized and written. Throughput = frames / wall
time; the median over the repeats. One-by-one = one warm ``Localizer`` running the logs
in turn (one core): its results are the reference the two batches must equal exactly.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._common import machine
from rho_track.io_utils import atomic_write_text
from rho_track.pipeline.batch import localize_batch
from rho_track.pipeline.demo import DemoConfig, render_sequence
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.results import read_result

TRACKS = ("per_frame", "filtered", "smoothed")


def _same(a: Path, b: Path) -> bool:
    ra, rb = read_result(a), read_result(b)
    return all(np.array_equal(ra.tracks[k], rb.tracks[k], equal_nan=True) for k in TRACKS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=8)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default="bench/results/batch.json")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    logs = []
    for i in range(args.logs):
        p, _ = render_sequence(work / "in" / f"seq{100 + i}.mcap",
                               DemoConfig(frames=args.frames, sequence=100 + i))  # fmt: skip
        logs.append(p)
    frames = args.logs * args.frames
    cfg = LocalizeConfig()
    t0 = time.perf_counter()
    loc = Localizer("helsinki", cfg)
    ref = [loc.run(p, work / "one" / f"{p.stem}.rho.mcap").path for p in logs]
    one_s = time.perf_counter() - t0
    runs: dict[str, list[float]] = {"local": [], "ray": []}
    same: dict[str, bool] = {"local": True, "ray": True}
    for r in range(args.repeats):
        for engine in ("local", "ray"):
            out = work / f"{engine}{r}"
            t0 = time.perf_counter()
            b = localize_batch(logs, "helsinki", out, cfg, workers=2, progress=False,
                               engine=engine)  # fmt: skip
            runs[engine].append(time.perf_counter() - t0)
            assert not b.failed, b.failed
            by_log = {x.log: x.path for x in b.results}
            same[engine] &= all(_same(a, by_log[p]) for p, a in zip(logs, ref, strict=True))
    med = {k: statistics.median(v) for k, v in runs.items()}
    res = {
        "machine": machine(),
        "logs": args.logs,
        "frames_per_log": args.frames,
        "one_by_one_s": round(one_s, 2),
        "one_by_one_frames_per_s": round(frames / one_s, 3),
        "wall_s": {k: [round(x, 2) for x in v] for k, v in runs.items()},
        "frames_per_s": {k: round(frames / v, 3) for k, v in med.items()},
        "ray_vs_local": round(med["local"] / med["ray"], 3),  # throughput ratio
        "bit_identical_to_one_by_one": same,
    }
    atomic_write_text(args.out, json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
