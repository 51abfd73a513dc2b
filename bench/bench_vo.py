"""Visual odometry benchmark (sequences.visual_odometry) on rendered sequences of the
Helsinki held-out region (the demo's trajectories), against their ground truth.

Part 1, VO alone, per sequence and image variation, at ``--width x --width/2`` panoramas:
increments and failed pairs (by reason), heading drift (the heading error of the VO chain
at the end, and its largest over the sequence, per 100 m of path), the relative pose error
per frame pair (translation m, rotation deg, medians), the step-length error of the GPS
scale (median |VO step / true step - 1|), the direction-of-travel error (median, p90),
VO's time per frame (median over the frames, images already decoded), and VO again
without GPS, scaled by the ground at the log's camera height: the share of increments
the ground scaled, their step-length error and path length over the true one.

Part 2, the localizer (shipped checkpoint, default settings) on the demo sequence at the
model's 512 x 256 with the log's simulated odometry (``--odometry log``), visual odometry
(``vo``) and none (``none``): per_frame / filtered / smoothed PR@1/5 m and frames/s.

    .venv/bin/python -m bench.bench_vo --out bench/results/vo.json
    .venv/bin/python -m bench.bench_vo --table bench/results/vo.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bench._common import machine
from rho_track.geo import between, yaw_difference
from rho_track.pipeline.demo import DemoConfig, render_sequence
from rho_track.pipeline.keys import TRACKS
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.report import build_report, read_result
from sequences import open_log
from sequences.visual_odometry import VisualOdometry, VoConfig


def ground_metrics(log: Path, cfg: VoConfig) -> dict[str, Any]:
    """VO without GPS, scaled by the ground at the log's camera height: the share of the
    increments the ground scaled, their median |step / true step - 1| and the ratio of
    their path length to the true one."""
    reader = open_log(log)
    vo = VisualOdometry(cfg, reader.meta.camera_height_m)
    rows, prev = [], None
    for f in reader:
        vo.step(dataclasses.replace(f, gps=None))
        if prev is not None and vo.last is not None and vo.last.scale_source == "ground":
            assert f.ground_truth is not None
            rows.append((float(np.hypot(vo.last.forward_m, vo.last.left_m)),
                         float(np.hypot(*(f.ground_truth[:2] - prev[:2])))))  # fmt: skip
        prev = f.ground_truth
    n = vo.stats["increments"]
    if not rows:
        return {"ground_share": 0.0, "step_error_median": None, "path_ratio": None}
    est, true = np.array(rows).T
    return {
        "ground_share": round(len(rows) / max(n, 1), 3),
        "step_error_median": round(float(np.median(np.abs(est / np.maximum(true, 1e-6) - 1))), 3),
        "path_ratio": round(float(est.sum() / true.sum()), 3),
    }


def vo_metrics(log: Path, cfg: VoConfig) -> dict[str, Any]:
    frames = list(open_log(log))
    vo = VisualOdometry(cfg)
    poses, times = [], []
    for f in frames:
        t0 = time.perf_counter()
        poses.append(vo.step(f))
        times.append(time.perf_counter() - t0)
    gt = np.array([f.ground_truth for f in frames])
    ok = [i for i, p in enumerate(poses) if p is not None]
    V, G = np.array([poses[i] for i in ok]), gt[ok]
    length = float(np.hypot(*np.diff(gt[:, :2], axis=0).T).sum())
    drift = np.array([yaw_difference(V[k, 2] - V[0, 2], G[k, 2] - G[0, 2]) for k in range(len(ok))])
    rv = np.array([between(V[k - 1], V[k]) for k in range(1, len(ok))])
    rg = np.array([between(G[k - 1], G[k]) for k in range(1, len(ok))])
    t_err = np.hypot(*(rv[:, :2] - rg[:, :2]).T)
    r_err = np.abs(yaw_difference(rv[:, 2], rg[:, 2]))
    step = np.hypot(*rv[:, :2].T) / np.maximum(np.hypot(*rg[:, :2].T), 1e-6) - 1.0
    dirn = np.degrees(np.arctan2(rv[:, 1], rv[:, 0]) - np.arctan2(rg[:, 1], rg[:, 0]))
    dirn = np.abs((dirn + 180.0) % 360.0 - 180.0)
    stats = Counter(vo.stats)
    return {
        "frames": len(frames),
        "path_m": round(length, 1),
        "increments": stats.pop("increments", 0),
        "side_view_used": stats.pop("side view used", 0),
        "turns_reversed": stats.pop("turn reversed (the forward crops' inliers)", 0),
        "no_increment": {k: v for k, v in sorted(stats.items()) if k not in ("first frame",)},
        "heading_drift_end_deg_per_100m": round(100 * abs(float(drift[-1])) / length, 2),
        "heading_drift_max_deg_per_100m": round(100 * float(np.abs(drift).max()) / length, 2),
        "rpe_translation_m_median": round(float(np.median(t_err)), 3),
        "rpe_rotation_deg_median": round(float(np.median(r_err)), 3),
        "step_error_median": round(float(np.median(np.abs(step))), 3),
        "direction_error_deg_median": round(float(np.median(dirn)), 2),
        "direction_error_deg_p90": round(float(np.percentile(dirn, 90)), 2),
        "ms_per_frame_median": round(1e3 * float(np.median(times)), 1),
        "frames_per_s": round(1.0 / float(np.median(times)), 2),
    }


def localize_modes(log: Path, modes: list[str], tmp: Path) -> dict[str, Any]:
    out = {}
    for mode in modes:
        loc = Localizer("helsinki", LocalizeConfig(odometry=mode))
        res = loc.run(log, tmp / f"{mode}.rho.mcap")
        rep = build_report([read_result(res.path)])
        out[mode] = {
            k: {m: rep[k][m] for m in ("PR@1m", "PR@5m", "OR@5deg")} for k in TRACKS if k in rep
        }
        out[mode]["frames_per_s"] = res.timings["frames_per_s"]
    return out


def table(res: dict[str, Any]) -> str:
    lines = [
        "| sequence | variation | increments / pairs | drift deg/100 m end (max) | RPE m / deg "
        "| step err | direction err med / p90 deg | ms / frame | no GPS: ground-scaled share, "
        "step err, path ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in res["vo"]:
        m = row["metrics"]
        lines.append(
            f"| {row['sequence']} ({row['travel_mode']}) | {row['variation']} | "
            f"{m['increments']} / {m['frames'] - 1} | {m['heading_drift_end_deg_per_100m']} "
            f"({m['heading_drift_max_deg_per_100m']}) | {m['rpe_translation_m_median']} / "
            f"{m['rpe_rotation_deg_median']} | {m['step_error_median']} | "
            f"{m['direction_error_deg_median']} / {m['direction_error_deg_p90']} | "
            f"{m['ms_per_frame_median']} | {_ground_cell(row.get('ground'))} |"
        )
    if res.get("localize"):
        lines += ["", "| odometry | track | PR@1m | PR@5m | OR@5deg | frames/s |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for mode, r in res["localize"].items():
            for k in TRACKS:
                if k in r:
                    t = r[k]
                    lines.append(f"| {mode} | {k} | {t['PR@1m']:.1f} | {t['PR@5m']:.1f} | "
                                 f"{t['OR@5deg']:.1f} | {r['frames_per_s']:.2f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _ground_cell(g: dict[str, Any] | None) -> str:
    if not g:
        return "-"
    return f"{g['ground_share']} / {g['step_error_median']} / {g['path_ratio']}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--sequences", default="100,101", help="demo sequence indices")
    ap.add_argument("--variations", default="clean,rain,night,mb")
    ap.add_argument("--width", type=int, default=1024, help="panorama width for part 1")
    ap.add_argument("--localize-frames", type=int, default=60, help="0: skip part 2")
    ap.add_argument("--modes", default="log,vo,none")
    ap.add_argument("--out", help="results JSON")
    ap.add_argument("--table", help="print the table of a results JSON")
    args = ap.parse_args()
    if args.table:
        print(table(json.loads(Path(args.table).read_text())), end="")
        return
    res: dict[str, Any] = {"machine": machine(), "vo_config": VoConfig().__dict__, "vo": []}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for q in (int(v) for v in args.sequences.split(",")):
            for var in args.variations.split(","):
                cfg = DemoConfig(frames=args.frames, sequence=q, width=args.width,
                                 height=args.width // 2, variation=var)  # fmt: skip
                log, info = render_sequence(tmp / f"q{q}-{var}.mcap", cfg)
                m = vo_metrics(log, VoConfig())
                g = ground_metrics(log, VoConfig())
                res["vo"].append({"sequence": q, "travel_mode": info["travel_mode"],
                                  "variation": var, "width": args.width, "metrics": m,
                                  "ground": g})  # fmt: skip
                print(f"q{q} {var}: {m} ground {g}", flush=True)
        if args.localize_frames > 0:
            log, _ = render_sequence(tmp / "loc.mcap", DemoConfig(frames=args.localize_frames))
            res["localize_frames"] = args.localize_frames
            res["vo_512"] = vo_metrics(log, VoConfig())
            res["localize"] = localize_modes(log, args.modes.split(","), tmp)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(table(res), end="")


if __name__ == "__main__":
    main()
