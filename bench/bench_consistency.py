"""Consistency of the filtered and smoothed covariances: the share of frames whose error
lies inside the track's 95 % ellipse, with PR@1/5 m and ATE, for settings of
``tracking.modes.min_mass`` (``rho_track.pipeline.smoothing``), on the demo's sequence
(``rho-track demo`` writes it as ``sequence.mcap``) and three 100-frame rendered logs
(bavaria_small seed 21, south_tyrol_small 22, helsinki 23).

    .venv/bin/python -m bench.bench_consistency --demo-log rho-demo/sequence.mcap \\
        --min-mass 0,0.05 > bench/results/modes_min_mass_ab.txt
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from rho_track.config import override
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.results import read_result
from rho_track.pipeline.trajectory_metrics import consistency, nees
from sequences.synth import write_synth_log

LOGS = (("bavaria_small", 21), ("south_tyrol_small", 22), ("helsinki", 23))


def row(path: Path) -> dict[str, dict[str, float]]:
    r = read_result(path)
    out = {}
    for k in ("filtered", "smoothed"):
        err = np.hypot(*(r.tracks[k][:, :2] - r.truth[:, :2]).T)
        cons = consistency(nees(r.tracks[k], r.truth, r.covariance[k])) or {}
        out[k] = {
            "PR1": round(100 * float(np.mean(err < 1)), 1),
            "PR5": round(100 * float(np.mean(err < 5)), 1),
            "inside95": round(float(cons.get("inside_95_ellipse_percent", np.nan)), 1),
            "ate": round(float(np.sqrt(np.mean(err**2))), 2),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo-log", type=Path, help="the demo's sequence.mcap (helsinki)")
    ap.add_argument("--min-mass", default="0,0.05")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        logs = [("helsinki", a.demo_log)] if a.demo_log else []
        for m, seed in LOGS:
            logs.append((m, write_synth_log(m, Path(tmp) / f"{m}{seed}.mcap", 100, seed=seed)))
        for mm in (float(v) for v in a.min_mass.split(",")):
            for m, log in logs:
                loc = Localizer(m, override(LocalizeConfig(), {"tracking.modes.min_mass": mm}))
                res = loc.run(log, Path(tmp) / f"{log.stem}-{mm}.rho.mcap")
                print(mm, log.stem, json.dumps(row(res.path)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
