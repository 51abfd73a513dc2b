"""Benchmark: ``localize`` end to end (frames/s) on a rendered held-out sequence, the
adaptive filter tile (its volume cropped by the model's border band, the default; and
the jittered uncropped tile before it, ``rho_track.pipeline.sequential`` 7. and
10.) against a fixed full tile, and torch threads.

    .venv/bin/python -m bench.bench_localize [--frames 60] [--repeats 3] [--threads 1,2]
        [--memory 30,120]

The sequence is the demo's (``rho_track.pipeline.demo``: Helsinki held-out region, 512 x 256
panoramas, synthetic-sequences noise), truncated to ``--frames``. Each configuration runs
``--repeats`` times, interleaved, on one warm ``Localizer`` (checkpoint and map loaded
once, as for several logs); frames/s is frames / wall time of ``Localizer.run`` (reading,
decoding, both matchings, filter, modes, smoothing, writing the output MCAP). The stage
times and the recall of each configuration come from its last run.

``--memory N1,N2``: peak RSS of ``localize`` on the first N1 and N2 frames of the sequence,
each in a fresh process (streaming: the peak should not grow with the length).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from bench._common import machine
from rho_track.config import override
from rho_track.pipeline.demo import DemoConfig, render_sequence
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.report import build_report, read_result
from rho_track.pipeline.sequential import SequentialConfig
from sequences import LogWriter, open_log

STAGES = ("encode_s", "match_per_frame_s", "match_filter_s", "filter_s", "modes_s", "smooth_s")


_RSS = """
import resource, sys
from rho_track.pipeline.localize import localize
localize(sys.argv[1], "helsinki", sys.argv[2], checkpoint=sys.argv[3] or None)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def truncated(src: Path, dst: Path, n: int) -> Path:
    reader = open_log(src)
    with LogWriter(dst, reader.meta) as w:
        for f in reader:
            if f.index >= n:
                break
            w.write(f, image_bytes=f.extra["image_bytes"])
    return dst


def memory(log: Path, lengths: list[int], tmp: Path, checkpoint: str | None) -> None:
    print("\n| frames | peak RSS |\n|---|---|")
    for n in lengths:
        part = truncated(log, tmp / f"part{n}.mcap", n)
        cmd = [sys.executable, "-c", _RSS, str(part), str(tmp / f"m{n}.mcap"), checkpoint or ""]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        print(f"| {n} | {float(out.split()[-1]):.0f} MiB |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1", help="comma list of torch thread counts")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped one")
    ap.add_argument("--log", default=None, help="an existing log instead of rendering one")
    ap.add_argument("--memory", default="", help="comma list of lengths for the RSS check")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(args.log) if args.log else Path(tmp) / "seq.mcap"
        lengths = [int(v) for v in args.memory.split(",") if v]
        if not args.log:
            render_sequence(log, DemoConfig(frames=max([args.frames, *lengths])))
        if lengths:
            memory(log, lengths, Path(tmp), args.checkpoint)
        if args.repeats < 1:
            return
        configs = {}
        for th in (int(t) for t in args.threads.split(",")):
            variants = {
                "adaptive tile, 16 m band cropped (default)": {},
                "adaptive tile, jittered 8 m, no crop": {
                    "tiles.margin_m": 0.0, "tiles.jitter_m": 8.0, "tiles.min_half_size_m": 16.0,
                },
                "fixed 32 m tile": {"tiles.adaptive": False},
            }  # fmt: skip
            for label, kw in variants.items():
                name = f"{label}, {th} thread(s)"
                tc = override(SequentialConfig(), kw)
                cfg = LocalizeConfig(threads=th, tracking=tc)
                configs[name] = Localizer("helsinki", cfg, args.checkpoint)
        part = truncated(log, Path(tmp) / "bench.mcap", args.frames)
        fps: dict[str, list[float]] = {n: [] for n in configs}
        last = {}
        for rep in range(args.repeats):
            for name, loc in configs.items():
                torch.set_num_threads(loc.config.threads)  # the last Localizer set its own
                res = loc.run(part, Path(tmp) / f"out{rep}.mcap")
                fps[name].append(res.timings["frames_per_s"])
                last[name] = res
        n = last[next(iter(last))].counts["frames"]
        print(f"\n{n} frames, median of {args.repeats} runs (all runs)\n")
        print("| configuration | frames/s | " + " | ".join(STAGES) + " | PR@5m filtered |")
        print("|---|---|" + "---|" * len(STAGES) + "---|")
        for name, res in last.items():
            rep = build_report([read_result(res.path)])
            per = " | ".join(f"{1000 * res.timings.get(s, 0.0) / n:.0f} ms" for s in STAGES)
            runs = ", ".join(f"{v:.2f}" for v in fps[name])
            print(
                f"| {name} | {statistics.median(fps[name]):.2f} ({runs}) | {per} | "
                f"{rep['filtered']['PR@5m']:.1f} |"
            )


if __name__ == "__main__":
    main()
