"""Trace of the whole-map search over a rendered sequence, never locking: per frame the
dominant mode's mass and error, the runner-up mode (the position marginal's best peak
outside the lock radius), and the fine volume on a tile around the mode (its peak's
distance from the mode, its contrast: peak minus log-mean-exp). For choosing lock and
verification rules offline, against the truth.

    .venv/bin/python -m bench.trace_global --map helsinki --travel walk --seed 201 \\
        --frames 120 --out bench/results/trace_walk201.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bench.bench_global import render
from rho_track.geo import yaw_difference
from rho_track.io_utils import atomic_write_text
from rho_track.osm.map import map_tile
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.sensors import SensorReader
from sequences import open_log


def runner_up(search: Any, prob: np.ndarray, mode_xy: np.ndarray) -> tuple[float, float]:
    """The position marginal's best peak outside the lock radius of the mode: its mass
    within the lock radius and its position's distance from the mode."""
    g = search.feats.grid
    pos = prob.sum(0)
    r = int(np.ceil(search.config.lock_radius_m / g.resolution))
    u, v = (round(c) for c in g.world_to_pixel(mode_xy))
    masked = pos.copy()
    masked[max(v - 2 * r, 0) : v + 2 * r + 1, max(u - 2 * r, 0) : u + 2 * r + 1] = 0.0
    vb, ub = np.unravel_index(int(np.argmax(masked)), masked.shape)
    win = pos[max(vb - r, 0) : vb + r + 1, max(ub - r, 0) : ub + r + 1].sum()
    xy = g.pixel_to_world((ub, vb))
    return float(win), float(np.hypot(*(xy - mode_xy)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="helsinki")
    ap.add_argument("--travel", default="walk")
    ap.add_argument("--seed", type=int, default=201)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    loc = Localizer(a.map, LocalizeConfig())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        log = render(a.map, Path(tmp) / "t.mcap", a.travel, a.seed, a.frames)
        reader = open_log(log)
        osm = loc.map_for(reader.meta)
        search = loc.global_search(osm)
        sensors = SensorReader(use_gps=False)
        counts: Counter[str] = Counter()
        for frame in reader:
            inp = sensors.read(frame, counts)
            enc = loc.matcher.encode(frame)
            t = loc.matcher.temperature_of(enc) if enc is not None else None
            search.step(enc, inp.delta, inp.dt, t)
            prob = np.exp(search.filter.log_belief)
            est, mass = search.mode(prob)
            gt = frame.ground_truth
            assert gt is not None, "a rendered log has ground truth"
            err = float(np.hypot(*(est.pose[:2] - gt[:2])))
            r_mass, r_dist = runner_up(search, prob, est.pose[:2])
            row: dict[str, Any] = {
                "frame": frame.index, "mass": round(mass, 4), "err_m": round(err, 1),
                "yaw_err_deg": round(abs(float(yaw_difference(est.pose[2], gt[2]))), 1),
                "runner_up_mass": round(r_mass, 4), "runner_up_dist_m": round(r_dist, 1),
            }  # fmt: skip
            tile = map_tile(osm, float(est.pose[0]), float(est.pose[1]), 32.0)
            if tile is not None and enc is not None:
                vol, log_ev = loc.matcher.scored_volume(enc, tile)
                _k, v, u = np.unravel_index(int(np.argmax(vol)), vol.shape)
                peak = tile.grid.pixel_to_world((u, v))
                flat = float(
                    np.log(np.mean(np.exp(vol.astype(np.float64) - vol.max()))) + vol.max()
                )
                row |= {"fine_peak_from_mode_m": round(float(np.hypot(*(peak - est.pose[:2]))), 1),
                        "fine_contrast": round(float(vol.max()) - flat, 2),
                        "fine_log_ev": round(float(log_ev), 2)}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    atomic_write_text(a.out, json.dumps({"map": a.map, "travel": a.travel, "seed": a.seed,
                                         "frames": rows}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
