"""Benchmark: particle filter step, batch smoothing time vs length, measurement factors.

    .venv/bin/python -m bench.bench_filters [--repeats 7] [--quick]

Goals: a particle filter step with 10,000 particles (likelihood lookup +
predict + resample) <= 5 ms; batch smoothing of a 1,000-frame sequence <= 2 s; smoothing
time linear in length (1,000 vs 10,000 frames). Also measures which measurement factor
the smoother should use on multi-modal synthetic volumes (the choice documented in
filters/factor_graph.py). Synthetic data comes from filters/simulate.py.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numpy.typing import NDArray

from bench._common import machine, median_time
from filters import simulate
from filters.estimates import dominant_mode, suggest_tile
from filters.factor_graph import (
    GpsFix2,
    SmootherConfig,
    SmoothResult,
    smooth_batch,
    smoother_config,
)
from filters.likelihood import VolumeLikelihood, VolumeMode
from filters.motion import OdometryNoise, propagate
from filters.particle import ParticleFilter, ParticleFilterConfig, initial_particles
from filters.resample import normalize_log_weights, systematic_resample

F64 = NDArray[np.float64]
MEAS_COV = np.diag([0.3**2, 0.3**2, 2.0**2])


def bench_particle_step(repeats: int, num_yaw: int) -> None:
    rng = np.random.default_rng(0)
    grid = simulate.tile_grid((0.0, 0.0), 32.0)  # tiny config: 128 x 128 px
    truth = np.array([1.0, -2.0, 30.0])
    vol = simulate.frame_volume(grid, num_yaw, truth, rng, sigma_m=3.0, sigma_deg=15.0)
    t_adapter, _ = median_time(lambda: VolumeLikelihood(vol, grid), repeats)
    lik = VolumeLikelihood(vol, grid)
    t_sampler, _ = median_time(lambda: VolumeLikelihood(vol, grid).sample(300, rng), repeats)
    noise = OdometryNoise()
    particles, log_w = initial_particles(10_000, rng, lik, truth[:2], np.diag([25.0, 25.0]))
    delta = np.array([1.5, 0.0, 2.0])
    step_rng = np.random.default_rng(1)

    def step() -> None:  # predict + likelihood lookup + systematic resample (always)
        p = propagate(particles, delta, noise, step_rng)
        lw = normalize_log_weights(log_w + lik.log_likelihood(p))
        p = p[systematic_resample(np.exp(lw), step_rng)]

    t_step, _ = median_time(step, repeats * 5)
    t_lookup, _ = median_time(lambda: lik.log_likelihood(particles), repeats * 5)
    t_est, _ = median_time(lambda: dominant_mode(particles, log_w), repeats * 5)
    conf_inj = ParticleFilterConfig(num_particles=10_000)
    pf2 = ParticleFilter(conf_inj, np.random.default_rng(2))
    pf2.initialize(lik, truth[:2], np.diag([25.0, 25.0]))
    pf2.update(lik)  # builds the sampler once

    def step_full() -> None:
        pf2.predict(delta)
        pf2.update(lik)

    t_full, _ = median_time(step_full, repeats * 5)
    print(f"\nparticle filter, 10,000 particles, volume {num_yaw} x 128 x 128:")
    print(f"  step (predict + lookup + resample): {t_step * 1e3:.2f} ms   [goal <= 5 ms]")
    print(f"  of which likelihood lookup: {t_lookup * 1e3:.2f} ms")
    print(f"  dominant-mode estimate: {t_est * 1e3:.2f} ms (predict and update each return one)")
    print(
        f"  ParticleFilter.predict + update as localize runs them (3 % injection, "
        f"resample when ESS < N/2, both estimates): "
        f"{t_full * 1e3:.2f} ms"
    )
    print(
        f"  per frame, once: adapter {t_adapter * 1e3:.1f} ms + volume sampler "
        f"{(t_sampler - t_adapter) * 1e3:.1f} ms"
    )


def synthetic_modes(n: int, rng: np.random.Generator, wrong: float = 0.25):
    """VolumeMode lists as VolumeLikelihood.modes gives them: the true mode and a distractor
    8-30 m away that outweighs it in ``wrong`` of the frames."""
    truth = simulate.trajectory(n, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    modes = []
    for t in truth:
        good = VolumeMode(
            t + np.r_[rng.normal(0, 0.3, 2), rng.normal(0, 2.0)], MEAS_COV, np.log(0.6), 0
        )
        ang, r = rng.uniform(0, 2 * np.pi), rng.uniform(8, 30)
        bad_pose = t + np.r_[r * np.cos(ang), r * np.sin(ang), rng.uniform(-90, 90)]
        is_wrong = rng.random() < wrong
        bad = VolumeMode(bad_pose, MEAS_COV, np.log(0.8 if is_wrong else 0.3), 0)
        modes.append([bad, good] if is_wrong else [good, bad])
    # initialized as from the filter: near the truth (dead reckoning over 1,000+ frames
    # drifts by hundreds of metres and is not what the smoother starts from)
    initial = truth + rng.normal(0, [0.5, 0.5, 2.0], truth.shape)
    return truth, deltas, modes, initial


def _timed_smooth(
    initial: np.ndarray,
    deltas: list[np.ndarray],
    modes: list[list[VolumeMode]],
    gps: list[GpsFix2 | None] | None,
    conf: SmootherConfig,
    repeats: int,
) -> tuple[float, SmoothResult]:
    out: list[SmoothResult] = []

    def run() -> None:
        out.append(smooth_batch(initial, deltas, modes, gps, conf))

    t, _ = median_time(run, repeats)
    return t, out[-1]


def bench_smoothing(repeats: int, lengths: list[int]) -> None:
    print(
        "\nbatch smoothing (Levenberg-Marquardt), synthetic 2-mode measurements, "
        "top mode wrong in 25 % of frames:"
    )
    base: dict[str, float] = {}
    for n in lengths:
        truth, deltas, modes, initial = synthetic_modes(n, np.random.default_rng(n))
        for meas in ("mode", "max_mixture"):
            conf = smoother_config(measurement=meas)
            r = max(1, repeats if n <= 1000 else repeats // 3)
            t, res = _timed_smooth(initial, list(deltas), modes, None, conf, r)
            ate = float(np.sqrt(np.mean(simulate.position_errors(res.poses, truth) ** 2)))
            ratio = ""
            if meas in base:
                ratio = f", {t / base[meas]:.1f}x the {lengths[0]}-frame time"
            else:
                base[meas] = t
            print(
                f"  {n:>6} frames, {meas:<11}: {t:.3f} s = {t / n * 1e6:.0f} us/frame "
                f"({res.rounds} LM solves, ATE {ate:.2f} m){ratio}   [goal <= 2 s at 1,000]"
            )


def _walk(n: int, seed: int, gps_sd_m: float) -> tuple[np.random.Generator, F64, F64, F64]:
    """A seeded synthetic walk: its stream, truth, drifting odometry and noisy GPS."""
    rng = np.random.default_rng(seed)
    truth = simulate.trajectory(n, rng)
    deltas = simulate.drifting_odometry(truth, rng)
    return rng, truth, deltas, truth[:, :2] + rng.normal(0, gps_sd_m, (n, 2))


def bench_measurement_choice(n: int) -> None:
    """The filter on multi-modal synthetic volumes, then each smoother variant."""
    rng, truth, deltas, gps = _walk(n, 42, gps_sd_m=5.0)
    gcov = np.diag([25.0, 25.0])
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(43))
    filtered, modes = [], []
    n_wrong = 0
    t0 = time.perf_counter()
    for i in range(n):
        if i == 0:
            grid = simulate.tile_grid(gps[0], 24.0)
        else:
            grid = simulate.tile_grid(
                *suggest_tile(pf.predict(deltas[i - 1]), max_half_size_m=24.0)
            )
        is_wrong = rng.random() < 0.25  # a distractor outweighs the true mode
        vol = simulate.frame_volume(
            grid,
            64,
            truth[i],
            rng,
            meas_sd_m=0.5,
            num_distractors=1,
            distractor_weight=1.6 if is_wrong else 0.4,
        )
        lik = VolumeLikelihood(vol, grid)
        if i == 0:
            pf.initialize(lik, gps[0], gcov)
        filtered.append(pf.update(lik, gps[i], gcov).pose)
        ms = lik.modes(3)
        n_wrong += int(simulate.position_errors(ms[0].pose, truth[i]) > 3.0)
        modes.append(ms)
    t_loop = time.perf_counter() - t0
    f = np.stack(filtered)

    def ate(p: np.ndarray) -> float:
        return float(np.sqrt(np.mean(simulate.position_errors(p, truth) ** 2)))

    print(
        f"\nmeasurement factor choice: {n} frames of synthetic volumes (64 x 96 x 96), "
        f"top mode > 3 m off in {100 * n_wrong / n:.0f} % of frames, "
        f"filter + volumes + modes {t_loop:.1f} s:"
    )
    print(f"  particle filter (initialization): ATE {ate(f):.2f} m")
    for meas in ("mode", "max_mixture"):
        for opt, kern in (("lm", "huber"), ("lm", "cauchy"), ("gnc", "none")):
            conf = smoother_config(measurement=meas, robust=kern, optimizer=opt)
            t, res = _timed_smooth(f, list(deltas), modes, [(g, gcov) for g in gps], conf, 3)
            name = "GNC-TLS" if opt == "gnc" else f"LM {kern}"
            print(
                f"  {meas:<11} + {name:<10}: ATE {ate(res.poses):.2f} m, "
                f"{t:.3f} s ({res.rounds} solves)"
            )


def bench_smoother_faults(n: int) -> None:
    """The smoother under a 40-frame GPS jump, and without odometry."""
    rng, truth, deltas, gps = _walk(n, 7, gps_sd_m=3.0)
    j0 = n // 3
    gps[j0 : j0 + 40, 0] += 100.0
    gcov = np.diag([9.0, 9.0])
    pf = ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(8))
    filtered, modes, motions = [], [], []
    for i in range(n):
        if i == 0:
            grid = simulate.tile_grid(truth[0, :2], 24.0)
        else:
            grid = simulate.tile_grid(*suggest_tile(pf.predict(None, 1.0), max_half_size_m=24.0))
            v, w = pf.mean_velocity()
            motions.append(np.array([v, 0.0, w]))
        vol = simulate.frame_volume(grid, 64, truth[i], rng, meas_sd_m=0.5, sigma_m=2.0)
        lik = VolumeLikelihood(vol, grid)
        if i == 0:
            pf.initialize(lik, truth[0, :2], gcov)
        filtered.append(pf.update(lik).pose)
        modes.append(lik.modes(3))
    f = np.stack(filtered)

    def ate(p: np.ndarray) -> float:
        return float(np.sqrt(np.mean(simulate.position_errors(p, truth) ** 2)))

    fixes = [(g, gcov) for g in gps]
    print(f"\nsmoother faults, {n} frames (filter on synthetic volumes, ATE {ate(f):.2f} m):")
    print(f"  GPS 100 m off on frames {j0}-{j0 + 39}, with odometry:")
    for opt, kern in (("lm", "huber"), ("lm", "cauchy"), ("gnc", "none")):
        conf = smoother_config(robust=kern, optimizer=opt)
        t, res = _timed_smooth(f, list(deltas), modes, fixes, conf, 3)
        e = simulate.position_errors(res.poses, truth)
        name = "GNC-TLS" if opt == "gnc" else f"LM + {kern}"
        print(f"    {name:<12}: ATE {ate(res.poses):.2f} m, max error in the jump "
              f"{e[j0 : j0 + 40].max():.2f} m, {t:.3f} s")  # fmt: skip
    print("  without odometry (no GPS), links between frames:")
    none = [None] * (n - 1)
    for name, mot in (("zero increment, inflated noise", None), ("filter velocity", motions)):
        res = smooth_batch(f, none, modes, None, smoother_config(), motions=mot)
        print(f"    {name:<31}: ATE {ate(res.poses):.2f} m")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="1,000 frames only, shorter runs")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    bench_particle_step(args.repeats, 64)
    bench_particle_step(args.repeats, 256)
    bench_smoothing(args.repeats, [1000] if args.quick else [1000, 10_000])
    bench_measurement_choice(300 if args.quick else 1000)
    bench_smoother_faults(300)


if __name__ == "__main__":
    main()
