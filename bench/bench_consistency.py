"""Consistency of the filtered and smoothed covariances: the share of frames whose error
lies inside the track's 95 % ellipse and the mean NEES (95 % and 2 when honest), with
PR@1/5 m and ATE, on the demo's sequence (``rho-track demo`` writes it as
``sequence.mcap``) and three 100-frame rendered logs (bavaria_small seed 21,
south_tyrol_small 22, helsinki 23).

``--min-mass`` compares settings of ``tracking.modes.min_mass``
(``rho_track.pipeline.smoothing``); ``--scales`` gives the smoothed track's consistency
with its marginal covariances times each factor (``SmootherConfig.covariance_scale``).
The factor leaves the estimate alone, so one run per log serves every factor: the runs
use factor 1 and NEES divides by the factor.

    .venv/bin/python -m bench.bench_consistency --demo-log rho-demo/sequence.mcap \\
        --min-mass 0,0.05 > bench/results/modes_min_mass_ab.txt
    .venv/bin/python -m bench.bench_consistency --demo-log rho-demo/sequence.mcap \\
        --scales 1,0.5,0.4,0.33 --out bench/results/smoothed_covariance_scale.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from rho_track.config import override
from rho_track.io_utils import atomic_write_text
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.results import read_result
from rho_track.pipeline.trajectory_metrics import consistency, nees
from sequences.synth import write_synth_log

LOGS = (("bavaria_small", 21), ("south_tyrol_small", 22), ("helsinki", 23))


def row(path: Path, scales: list[float]) -> dict[str, Any]:
    r = read_result(path)
    out: dict[str, Any] = {}
    for k in ("filtered", "smoothed"):
        err = np.hypot(*(r.tracks[k][:, :2] - r.truth[:, :2]).T)
        v = nees(r.tracks[k], r.truth, r.covariance[k])
        out[k] = {
            "PR1": round(100 * float(np.mean(err < 1)), 1),
            "PR5": round(100 * float(np.mean(err < 5)), 1),
            "ate": round(float(np.sqrt(np.mean(err**2))), 2),
        }
        for s in scales if k == "smoothed" else [1.0]:
            cons = consistency(v / s) or {}
            out[k][f"x{s:g}"] = {
                "inside95": round(float(cons.get("inside_95_ellipse_percent", np.nan)), 1),
                "nees": round(float(cons.get("mean_nees", np.nan)), 2),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo-log", type=Path, help="the demo's sequence.mcap (helsinki)")
    ap.add_argument("--min-mass", default="0.05")
    ap.add_argument("--scales", default="1", help="factors on the smoothed covariance")
    ap.add_argument("--out", type=Path, help="also write the rows as JSON")
    a = ap.parse_args(argv)
    scales = [float(v) for v in a.scales.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        logs = [("helsinki", a.demo_log)] if a.demo_log else []
        for m, seed in LOGS:
            logs.append((m, write_synth_log(m, Path(tmp) / f"{m}{seed}.mcap", 100, seed=seed)))
        for mm in (float(v) for v in a.min_mass.split(",")):
            for m, log in logs:
                cfg = override(
                    LocalizeConfig(),
                    {"tracking.modes.min_mass": mm, "tracking.smoother.covariance_scale": 1.0},
                )
                res = Localizer(m, cfg).run(log, Path(tmp) / f"{log.stem}-{mm}.rho.mcap")
                rows.append({"min_mass": mm, "log": log.stem, **row(res.path, scales)})
                print(json.dumps(rows[-1]), flush=True)
    if a.out:
        atomic_write_text(a.out, json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
