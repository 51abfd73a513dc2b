"""Global localization benchmark: rendered sequences localized without GPS (the whole map
searched, ``rho_track.pipeline.global_search``), with the shipped checkpoint.

Per map, ``--sequences`` rendered walks and drives (``rho-track synth``, seeds from
``--seed``, 512 x 256 panoramas), each localized with ``--gps off`` in every case of
``--cases``: ``odom`` (the log's drifting odometry), ``no_odom`` (the motion model alone).
Per case: the share of sequences localized, the median frames to localize, false-lock
frames (reported localized more than 10 m off), PR@1/5 m over the localized frames, the
whole sequence's filtered PR@5m, seconds per frame while searching and after.

    .venv/bin/python -m bench.bench_global --map helsinki --sequences 10 --frames 150 \\
        --out bench/results/global_helsinki.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench._common import machine
from rho_track.config import override
from rho_track.io_utils import atomic_write_text
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.report_metrics import lock_summary
from rho_track.pipeline.results import read_result
from sequences.synth import write_synth_log

CASES = {"odom": {"odometry": "log"}, "no_odom": {"odometry": "none"}}


def run_case(loc: Localizer, log: Path, out: Path) -> dict[str, Any]:
    res = loc.run(log, out)
    r = read_result(res.path)
    lock = lock_summary(r) or {}
    err = np.hypot(*(r.tracks["filtered"][:, :2] - r.truth[:, :2]).T)
    err = np.where(np.isfinite(err), err, np.inf)
    loc_frames = np.array(r.states) == "localized"
    n_search = res.counts.get("searching", 0)
    t = res.timings
    search_s = t.get("search_s", 0.0)  # the search's frames, their view encoding included
    after = max(len(err) - n_search, 1)
    return {
        **lock,
        "PR@1m_localized": round(100 * float(np.mean(err[loc_frames] < 1.0)), 2)
        if loc_frames.any()
        else None,
        "PR@5m_all": round(100 * float(np.mean(err < 5.0)), 2),
        "search_s_per_frame": round(search_s / max(n_search, 1), 3),
        "tracking_s_per_frame": round((t["wall_s"] - search_s) / after, 3),
        "wall_s": t["wall_s"],
    }


def summarize_case(rows: list[dict[str, Any]]) -> dict[str, Any]:
    localized = [r for r in rows if r.get("time_to_localize_frames", -1) >= 0]
    ttl = [r["time_to_localize_frames"] for r in localized]

    def med(key: str, rs: list[dict[str, Any]]) -> float | None:
        v = [r[key] for r in rs if r.get(key) is not None]
        return round(statistics.median(v), 3) if v else None

    return {
        "sequences": len(rows),
        "localized_share": round(100 * len(localized) / max(len(rows), 1), 1),
        "median_frames_to_localize": statistics.median(ttl) if ttl else None,
        "false_lock_frames": int(sum(r.get("false_lock_frames", 0) for r in rows)),
        "median_PR@1m_localized": med("PR@1m_localized", localized),
        "median_PR@5m_localized": med("PR@5m_localized", localized),
        "median_PR@5m_all": med("PR@5m_all", rows),
        "median_search_s_per_frame": med("search_s_per_frame", rows),
        "median_tracking_s_per_frame": med("tracking_s_per_frame", rows),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="helsinki")
    ap.add_argument("--sequences", type=int, default=10)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--seed", type=int, default=200, help="first render seed")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    cases = a.cases.split(",")
    result: dict[str, Any] = {"machine": machine(), "map": a.map, "frames": a.frames,
                              "cases": {}, "sequences": {}}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for i in range(a.sequences):
            seed = a.seed + i
            logs.append(write_synth_log(a.map, Path(tmp) / f"s{seed}.mcap", a.frames, seed=seed))
        for case in cases:
            cfg = override(LocalizeConfig(), {**CASES[case], "tracking.use_gps": False})
            cfg = override(cfg, a.set)
            loc = Localizer(a.map, cfg)
            rows = []
            for log in logs:
                row = run_case(loc, log, Path(tmp) / f"{log.stem}-{case}.rho.mcap")
                result["sequences"].setdefault(log.stem, {})[case] = row
                rows.append(row)
                print(f"{case} {log.stem}: {json.dumps(row)}", flush=True)
            result["cases"][case] = summarize_case(rows)
            print(f"{case}: {json.dumps(result['cases'][case])}", flush=True)
    if a.out:
        atomic_write_text(a.out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
