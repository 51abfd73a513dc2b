"""Benchmark: synthetic world build and panorama rendering on the bundled Helsinki map.

    .venv/bin/python -m bench.bench_render [--repeats 5] [--poses 50]

Goal: >= 10 panoramas/s at 1024 x 512 on the project's 2-core machine. Poses
are the frames of seeded trajectories (cameras on roads and paths, as in the data), so
the timing includes open squares as well as street canyons. Also timed: the same at
512 x 256 (the dataset default), all seven variations of one 512 x 256 frame, and a whole
dataset frame (render + variations) as the builder does it.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from bench._common import machine, median_time
from sequences import variations
from sequences.synth import SynthConfig, SynthScene
from sequences.synth.render import render_panorama
from sequences.synth.sequence import plan_sequence


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--poses", type=int, default=50)
    args = ap.parse_args()
    print(f"machine: {machine()}, numba threads: {numba.get_num_threads()}")

    t0 = time.perf_counter()
    scene = SynthScene.build("helsinki", seed=0, config=SynthConfig())
    w = scene.world
    print(
        f"helsinki: parse + world build ({w.grid.width} x {w.grid.height} cells at "
        f"{w.grid.resolution} m): {time.perf_counter() - t0:.2f} s (one run, incl. parse)"
    )
    plans = [plan_sequence(scene, i, 10) for i in range(max(1, args.poses // 10))]
    poses = [
        (p.trajectory.poses[k], p.trajectory.camera_height_m, p.appearance)
        for p in plans
        for k in range(p.n_frames)
    ][: args.poses]
    render_panorama(w, poses[0][0], poses[0][1], poses[0][2], None, 64, 32)  # compile

    for width, height in ((1024, 512), (512, 256)):

        def run(width: int = width, height: int = height) -> None:
            for pose, cam_h, app in poses:
                render_panorama(w, pose, cam_h, app, None, width, height)

        t, all_t = median_time(run, args.repeats)
        print(
            f"render {width} x {height}: median {len(poses) / t:.1f} panoramas/s "
            f"({1e3 * t / len(poses):.1f} ms each) over {args.repeats} runs of {len(poses)} "
            f"poses (best run {len(poses) / min(all_t):.1f}/s)"
        )

    pose, cam_h, app = poses[0]
    rng = np.random.default_rng(0)
    pano = render_panorama(w, pose, cam_h, app, rng, 512, 256)
    for name in variations.NAMES[1:]:
        t, _ = median_time(lambda n=name: variations.apply(n, pano.image, rng, pano.depth), 20)
        print(f"variation {name:5s} at 512 x 256: median {1e3 * t:.1f} ms")

    def frame() -> None:
        p = render_panorama(w, pose, cam_h, app, rng, 512, 256)
        for n in variations.NAMES[1:]:
            variations.apply(n, p.image, rng, p.depth)

    t, _ = median_time(frame, 20)
    print(f"dataset frame (512 x 256 render + 7 variations): median {1e3 * t:.1f} ms")


if __name__ == "__main__":
    main()
