"""Benchmark: sequence-log write/read speed for 1024 x 512 JPEG frames, and the peak RSS of
streaming a log at two lengths (it must not grow with the length).

    .venv/bin/python -m bench.bench_log [--frames 200] [--repeats 3] [--lengths 500 2000]

Frames are equirectangular panoramas with a textured, non-trivial picture (JPEG quality 90,
about 100-200 kB each). Peak RSS is measured in a fresh child process per length
(the resident set after opening the log, its maximum sampled every 25 frames while reading
every frame with decoding, and the process's ``ru_maxrss``).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench._common import machine, median_time
from sequences import CameraInfo, Frame, GpsFix, LogWriter, SequenceMeta, open_log, write_log
from sequences.log.writer import encode_image

W, H = 1024, 512
META = SequenceMeta(60.1699, 24.9384, "equirectangular", 1.6, "synthetic", "bench")


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    """A few distinct textured panoramas (smooth structure + fine noise, like a street)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    out = []
    for _ in range(n):
        ph = rng.uniform(0, 2 * np.pi, 6)
        base = [
            120 + 60 * np.sin(xx / 37 + ph[c]) * np.cos(yy / 23 + ph[c + 3]) + 30 * (yy / H)
            for c in range(3)
        ]
        img = np.stack(base, -1) + rng.normal(0, 12, (H, W, 3))
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def _frames(n: int, images: list[np.ndarray]) -> list[Frame]:
    cam = CameraInfo("equirectangular", W, H)
    cov = np.diag([9.0, 9.0, 25.0])
    frames = []
    for i in range(n):
        t = 1_700_000_000_000_000_000 + i * 100_000_000
        pose = np.array([0.5 * i, 0.1 * i, (3.0 * i) % 360.0])
        gps = GpsFix(t, 60.1699 + 1e-6 * i, 24.9384, 10.0, (0.0, 0.0), cov)
        frames.append(Frame(i, t, images[i % len(images)], cam, gps, pose, pose))
    return frames


def _write_prebuilt(path: Path, frames: list[Frame], jpegs: list[bytes]) -> None:
    with LogWriter(path, META) as w:
        for f in frames:
            w.write(f, image_bytes=jpegs[f.index % len(jpegs)])


def _rss_kib() -> int:
    """Current resident set size (KiB), from /proc."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def _rss_child(path: str) -> None:
    r = open_log(path)
    base = _rss_kib()
    n, top = 0, base
    for f in r:
        n += f.image is not None
        if n % 25 == 0:
            top = max(top, _rss_kib())
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"{n} {base} {top} {peak}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200, help="frames per speed run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lengths", type=int, nargs=2, default=[500, 2000])
    ap.add_argument("--rss-child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rss_child:
        _rss_child(args.rss_child)
        return

    print(f"machine: {machine()}")
    images = _images(8)
    jpegs = [encode_image(im) for im in images]
    print(f"frame: {W} x {H} RGB, JPEG q90 {np.mean([len(j) for j in jpegs]) / 1e3:.0f} kB")
    frames = _frames(args.frames, images)
    n = args.frames
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t_enc, _ = median_time(lambda: write_log(d / "w.mcap", META, frames), args.repeats)
        t_raw, _ = median_time(lambda: _write_prebuilt(d / "w2.mcap", frames, jpegs), args.repeats)
        path = d / "w.mcap"
        t_dec, _ = median_time(lambda: sum(1 for _ in open_log(path)), args.repeats)
        t_lazy, _ = median_time(
            lambda: sum(1 for _ in open_log(path, decode_images=False)), args.repeats
        )
        size = path.stat().st_size / n / 1e3
        print(f"write, JPEG encode included:   {n / t_enc:7.1f} frames/s  ({size:.0f} kB/frame)")
        print(f"write, pre-encoded JPEG bytes: {n / t_raw:7.1f} frames/s")
        print(f"read, JPEG decode included:    {n / t_dec:7.1f} frames/s")
        print(f"read, no image decoding:       {n / t_lazy:7.1f} frames/s")

        for length in args.lengths:
            p = d / f"len{length}.mcap"
            _write_prebuilt(p, _frames(length, images), jpegs)
            out = subprocess.run(
                [sys.executable, "-m", "bench.bench_log", "--rss-child", str(p)],
                check=True,
                capture_output=True,
                text=True,
            ).stdout.split()
            got, base, top, peak = (int(v) for v in out[-4:])
            print(
                f"stream {got:5d} frames ({p.stat().st_size / 1e6:.0f} MB): RSS after open "
                f"{base / 1024:.0f} MiB, max while streaming {top / 1024:.0f} MiB "
                f"(+{(top - base) / 1024:.1f} MiB), process peak {peak / 1024:.0f} MiB"
            )
            p.unlink()


if __name__ == "__main__":
    main()
