"""Global localization benchmark: rendered sequences localized without GPS (the whole map
searched, ``rho_track.pipeline.global_search``), with the shipped checkpoint (or
``--checkpoint``: a candidate before shipping).

Per map, ``--walks`` rendered walks (seeds from ``--seed``) and ``--drives`` drives (seeds
from ``--seed`` + 100), 1024 x 512 panoramas (the renderer's default), each localized with
``--gps off`` in every case of ``--cases``: ``odom`` (the log's drifting odometry), ``vo``
(the project's visual odometry from the images; without GPS its scale comes from the ground
at the log's camera height, and before that the search takes its direction at the forward
model's speed), ``no_odom`` (the search's forward motion model alone, at a
walk's 1.5 m/s or, for drives, ``--drive-speed``; both cases). Per case and travel
mode: the share of sequences localized, the median frames to localize, false-lock frames
(reported localized more than 10 m off), PR@1/5 m over the localized frames, the whole
sequence's filtered PR@5m, seconds per frame while searching and after; per sequence also
the hand-offs refused (``tracking.search.handoff_check``), the locks lost, the drops
forgiven (``tracking.search.lost_veto_m``) and the frames whose filter tile was off the map.

    .venv/bin/python -m bench.bench_global --map helsinki --walks 5 --drives 5 \\
        --frames 150 --out bench/results/global_helsinki.json

``--merge A.json B.json ... --out C.json`` summarizes runs side by side (other seeds, the
walks and the drives on two cores) as one.

``--areas`` instead times one searching frame (median of ``--repeats``) and the belief's
memory on squares of the map of the given areas (km^2, ``--search-area`` boxes about the
map's centre), with a rendered frame of the map.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._common import machine, median_time
from rho_track.config import override
from rho_track.io_utils import atomic_write_text
from rho_track.osm.map import load_map
from rho_track.pipeline.global_search import GlobalSearch, map_features
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.report_metrics import lock_summary
from rho_track.pipeline.results import read_result
from sequences.synth import SynthConfig, write_synth_log

CASES = {"odom": {"odometry": "log"}, "vo": {"odometry": "vo"}, "no_odom": {"odometry": "none"}}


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
    after = len(err) - n_search  # frames after the lock (0: it never localized)
    return {
        **lock,
        "PR@1m_localized": round(100 * float(np.mean(err[loc_frames] < 1.0)), 2)
        if loc_frames.any()
        else None,
        "PR@5m_all": round(100 * float(np.mean(err < 5.0)), 2),
        "search_s_per_frame": round(search_s / max(n_search, 1), 3),
        "tracking_s_per_frame": round((t["wall_s"] - search_s) / after, 3) if after else None,
        "wall_s": t["wall_s"],
        "handoff_rejected": res.counts.get("handoff_rejected", 0),
        "lost_lock": res.counts.get("lost_lock", 0),
        "lost_vetoed": res.counts.get("lost_vetoed", 0),
        "filter_off_map": res.counts.get("filter_off_map", 0),  # its tile centre off the map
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


def merge(results: list[dict[str, Any]]) -> dict[str, Any]:
    """One result of several (same map and frames, distinct sequences): the sequences
    together, every case summarized again as ``main`` does."""
    first = results[0]

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return r["map"], r["frames"], r.get("checkpoint", "shipped")

    if any(key(r) != key(first) for r in results):
        raise SystemExit("bench_global --merge: the files differ in map, frames or checkpoint")
    seqs: dict[str, dict[str, Any]] = {}
    for r in results:
        for name, cases in r["sequences"].items():
            seqs.setdefault(name, {}).update(cases)
    for cases in seqs.values():  # older files timed the frames "after" a lock that never came
        for row in cases.values():
            if row.get("frames_localized") == 0:
                row["tracking_s_per_frame"] = None
    out: dict[str, Any] = {**first, "sequences": seqs, "cases": {}}
    for case in dict.fromkeys(c for r in results for c in r["cases"]):
        rows = {t: [c[case] for n, c in seqs.items() if n.startswith(t) and case in c]
                for t in ("walk", "drive")}  # fmt: skip
        out["cases"][case] = {
            "all": summarize_case(rows["walk"] + rows["drive"]),
            **{t: summarize_case(r) for t, r in rows.items() if r},
        }
    return out


def render(map_name: str, out: Path, travel: str, seed: int, frames: int) -> Path:
    scene_cfg = override(SynthConfig(), {"trajectory.travel_modes": travel,
                                         "trajectory.travel_weights": "1"})  # fmt: skip
    return write_synth_log(map_name, out, frames, seed=seed, config=scene_cfg)


def time_areas(a: argparse.Namespace) -> dict[str, Any]:
    """Seconds per searching frame and the belief's size on squares of ``a.areas`` km^2."""
    from rho_track.pipeline.volumes import VolumeMatcher
    from sequences import open_log

    loc = Localizer(a.map, LocalizeConfig(), a.checkpoint)
    osm = load_map(a.map)
    x0, y0, x1, y1 = osm.grid.extent
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        log = render(a.map, Path(tmp) / "f.mcap", "walk", a.seed, 2)
        frame = next(iter(open_log(log)))
        matcher: VolumeMatcher = loc.matcher
        enc = matcher.encode(frame)
        for km2 in (float(v) for v in a.areas.split(",")):
            r = 500.0 * km2**0.5
            box = (cx - r, cy - r, cx + r, cy + r)
            sc = loc.tracking.search
            t0 = time.perf_counter()
            feats = map_features(matcher.model, osm, sc, None, box)
            feats_s = time.perf_counter() - t0
            search = GlobalSearch(feats, matcher.model, loc.temperature, sc)
            search.step(enc, None, 1.0)

            def one_frame(s: GlobalSearch = search) -> None:
                s.step(enc, np.array([3.0, 0.0, 0.0]), 1.0)

            med, times = median_time(one_frame, a.repeats)
            inside = float(np.isfinite(feats.log_prior).mean())
            rows[f"{km2:g}"] = {
                "box_km2": round((2 * r / 1000) ** 2, 3),
                "cells": int(search.filter.log_belief.size),
                "belief_MB": round(search.filter.log_belief.nbytes / 2**20, 1),
                "features_MB": round(feats.features.numpy().nbytes / 2**20, 1),
                "features_s": round(feats_s, 2),
                "search_s_per_frame": round(med, 3),
                "times_s": [round(t, 3) for t in times],
                "share_on_map": round(inside, 3),
            }
            print(f"{km2:g} km^2: {json.dumps(rows[f'{km2:g}'])}", flush=True)
    return {"machine": machine(), "map": a.map, "areas": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="helsinki")
    ap.add_argument("--walks", type=int, default=5)
    ap.add_argument("--drives", type=int, default=5)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--seed", type=int, default=200, help="first render seed")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--drive-speed", type=float, default=10.0, help="vo, no_odom drives (m/s)")
    ap.add_argument("--areas", help="comma-separated km^2: time the search on such areas")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--checkpoint", type=Path, help="a model other than the shipped one")
    ap.add_argument("--merge", nargs="+", type=Path, metavar="JSON",
                    help="summarize the sequences of these result files together (runs "
                    "of other seeds or travel modes, side by side) into --out")  # fmt: skip
    a = ap.parse_args(argv)
    if a.merge:
        merged = merge([json.loads(p.read_text()) for p in a.merge])
        if a.out:  # before the print: a closed pipe (``| head``) must not lose the file
            atomic_write_text(a.out, json.dumps(merged, indent=2) + "\n")
        print(json.dumps(merged["cases"], indent=2))
        return 0
    if a.areas:
        timed = time_areas(a)
        if a.out:
            atomic_write_text(a.out, json.dumps(timed, indent=2) + "\n")
        return 0
    cases = a.cases.split(",")
    result: dict[str, Any] = {"machine": machine(), "map": a.map, "frames": a.frames,
                              "checkpoint": str(a.checkpoint or "shipped"),
                              "cases": {}, "sequences": {}}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for travel, n, first in (("walk", a.walks, a.seed), ("drive", a.drives, a.seed + 100)):
            for seed in range(first, first + n):
                path = Path(tmp) / f"{travel}{seed}.mcap"
                logs.append((travel, render(a.map, path, travel, seed, a.frames)))
        for case in cases:
            rows: dict[str, list[dict[str, Any]]] = {"walk": [], "drive": []}
            for travel, log in logs:
                opts: dict[str, Any] = {**CASES[case], "tracking.use_gps": False}
                if case in ("no_odom", "vo") and travel == "drive":  # unscaled VO too
                    opts["tracking.search.speed_mps"] = a.drive_speed
                cfg = override(override(LocalizeConfig(), opts), a.set)
                loc = Localizer(a.map, cfg, a.checkpoint)
                row = run_case(loc, log, Path(tmp) / f"{log.stem}-{case}.rho.mcap")
                result["sequences"].setdefault(log.stem, {})[case] = row
                rows[travel].append(row)
                print(f"{case} {log.stem}: {json.dumps(row)}", flush=True)
            result["cases"][case] = {
                "all": summarize_case(rows["walk"] + rows["drive"]),
                **{t: summarize_case(r) for t, r in rows.items() if r},
            }
            print(f"{case}: {json.dumps(result['cases'][case])}", flush=True)
            if a.out:  # after every case: a long run keeps what it measured
                atomic_write_text(a.out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
