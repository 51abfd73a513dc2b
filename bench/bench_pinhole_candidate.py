"""A pinhole checkpoint against the shipped one on the 46 dashcam runs of bench_faults.

The sequence half of shipping a pinhole checkpoint (docs/MODEL_CARD.md has the
single-frame half): the candidate must be calibrated for both cameras first (on pinhole
frames the relocalization's thresholds scale by the panoramas' temperature over the
pinhole one: a candidate with only its pinhole frames calibrated relocalized 10-20 frames
late after a kidnapping), then the seven dashcam walks of bench_faults (``JOBS``: the
Helsinki, bavaria_small and Helsinki feature-poor walks with all ten cases, two more
walks per region with four) run with it, two at a time, and each run is set against the
baseline's recorded one: per_frame, filtered and smoothed PR@5m (PR@1m in brackets), the
filter's time to localize, and the issue's "never worse" checks (filtered PR@5m >=
max(per_frame, raw GPS) - 1, smoothed >= filtered - 1).

    .venv/bin/python -m bench.bench_pinhole_candidate CANDIDATE.safetensors --out runs/cand \\
        [--workers 2] [--baseline bench/results/faults_pinhole_tiny_v9e25] [--keep]

Writes ``<out>/candidate.json`` (the candidate file's SHA-256: an out folder holds one
candidate's runs, and another candidate is refused there), ``<out>/P1.json`` ...
(bench_faults' result files; a job whose file holds all its cases is not run again, so an
interrupted run resumes), ``<out>/against_baseline.txt`` and ``<out>/comparison.json``.
With the shipped checkpoint as the candidate (2026-12-25, AMD EPYC, 2 cores, the test
suite running beside it for the first 12 min) it took 19 min and reproduced all 46
recorded runs to the digit (bench/results/faults_pinhole_shipped_rerun_2026-12-25/).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from rho_track.errors import RhoTrackError
from rho_track.io_utils import atomic_write_text
from rho_track.model.checkpoint import read_checkpoint, uncalibrated

ALL_CASES = (
    "clean,no_odom,gps_jump,gps_dropout,gps_drift,odom_scale,kidnap,night,motion_blur,gps_jump_500"
)
FOUR_CASES = "clean,no_odom,kidnap,gps_jump"
JOBS: dict[str, list[str]] = {
    "P1": ["--region", "helsinki", "--cases", ALL_CASES],
    "P2": ["--region", "bavaria_small", "--cases", ALL_CASES],
    "P3": ["--region", "helsinki", "--route", "feature_poor", "--cases", ALL_CASES],
    "P4": ["--region", "helsinki", "--sequence", "103", "--cases", FOUR_CASES],
    "P5": ["--region", "helsinki", "--sequence", "104", "--cases", FOUR_CASES],
    "P6": ["--region", "bavaria_small", "--sequence", "103", "--cases", FOUR_CASES],
    "P7": ["--region", "bavaria_small", "--sequence", "104", "--cases", FOUR_CASES],
}
BASELINE = Path(__file__).parent / "results" / "faults_pinhole_tiny_v9e25"
CALIBRATE = (
    "rho-track calibrate --checkpoint {c} --dataset DATASET --variations all --max-frames 96 "
    "--out A.safetensors, then rho-track calibrate --checkpoint A.safetensors --dataset "
    "DATASET --camera pinhole --out B.safetensors"
)


def check_candidate(path: Path) -> None:
    """RhoTrackError unless ``path`` is a rho-track checkpoint calibrated for both cameras."""
    _, header = read_checkpoint(path)
    missing = uncalibrated(header.get("info") or {})
    if missing:
        raise RhoTrackError(
            f"{path} has no {' and no '.join(missing)} calibration; calibrate both first: "
            + CALIBRATE.format(c=path)
        )


def claim(out: Path, checkpoint: Path) -> None:
    """Bind ``out`` to the candidate file (its SHA-256 in ``candidate.json``); a folder
    bound to another file, or holding results without a binding, is refused."""
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    marker = out / "candidate.json"
    if marker.exists():
        try:
            bound = json.loads(marker.read_text()).get("file_sha256")
        except (ValueError, AttributeError):
            bound = None
        if bound != digest:
            raise RhoTrackError(
                f"{out} holds the runs of another candidate ({marker}); give another --out"
            )
        return
    if any((out / f"{n}.json").exists() for n in JOBS):
        raise RhoTrackError(f"{out} holds results of an unknown checkpoint; give another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        marker, json.dumps({"checkpoint": str(checkpoint), "file_sha256": digest}) + "\n"
    )


def job_cases(name: str) -> list[str]:
    return JOBS[name][JOBS[name].index("--cases") + 1].split(",")


def done(result: Path, name: str) -> bool:
    """Whether bench_faults' result file holds every case of the job (it is rewritten
    after each case, so a stopped job leaves a partial one)."""
    try:
        cases = json.loads(result.read_text())["cases"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return all(c in cases for c in job_cases(name))


def job_command(name: str, checkpoint: Path, out: Path, keep: bool) -> list[str]:
    """bench_faults' arguments for job ``name`` (after ``python -m bench.bench_faults``)."""
    args = ["--camera", "pinhole", *JOBS[name], "--checkpoint", str(checkpoint),
            "--set", "threads=1", "--out", str(out / f"{name}.json")]  # fmt: skip
    return args + (["--keep", str(out / name)] if keep else [])


def run_job(name: str, checkpoint: Path, out: Path, keep: bool) -> tuple[str, int, float]:
    cmd = [sys.executable, "-m", "bench.bench_faults", *job_command(name, checkpoint, out, keep)]
    t0 = time.monotonic()
    with open(out / f"{name}.log", "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False).returncode
    return name, rc, time.monotonic() - t0


def _pr(row: dict[str, Any], track: str, key: str = "PR@5m") -> float:
    return float(row[track][key])


def compare(
    baseline: dict[str, dict[str, Any]], candidate: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """Per run (job, case) in both, the baseline's and the candidate's per_frame / filtered
    / smoothed PR@5m and PR@1m and the filter's time to localize; the candidate's "never
    worse" misses; means over the runs. Inputs: job name -> bench_faults result."""
    rows = []
    for name in sorted(set(baseline) & set(candidate)):
        a_cases, b_cases = baseline[name]["cases"], candidate[name]["cases"]
        for case in [c for c in b_cases if c in a_cases]:
            a, b = a_cases[case], b_cases[case]
            row: dict[str, Any] = {"job": name, "case": case, "misses": []}
            for side, r in (("baseline", a), ("candidate", b)):
                row[side] = {
                    **{t: _pr(r, t) for t in ("per_frame", "filtered", "smoothed")},
                    **{f"{t}@1m": _pr(r, t, "PR@1m") for t in ("filtered", "smoothed")},
                    "gps": _pr(r, "gps"), "ttl": r["filtered"]["ttl"],
                }  # fmt: skip
            c = row["candidate"]
            if c["filtered"] < max(c["per_frame"], c["gps"]) - 1:
                row["misses"].append("filtered < max(per_frame, gps) - 1")
            if c["smoothed"] < c["filtered"] - 1:
                row["misses"].append("smoothed < filtered - 1")
            rows.append(row)
    keys = ("per_frame", "filtered", "filtered@1m", "smoothed", "smoothed@1m")
    means = {
        side: {k: round(float(np.mean([r[side][k] for r in rows])), 1) for k in keys}
        for side in ("baseline", "candidate")
    } if rows else {}  # fmt: skip
    return {"runs": len(rows), "means": means, "rows": rows,
            "misses": sum(bool(r["misses"]) for r in rows)}  # fmt: skip


def text(cmp: dict[str, Any], baseline: str, candidate: str) -> str:
    lines = [f"# {candidate} against {baseline}",
             "# per run: PR@5m baseline -> candidate (PR@1m in brackets); ttl: the filter's "
             "time to localize (frames)"]  # fmt: skip
    for r in cmp["rows"]:
        a, b = r["baseline"], r["candidate"]
        lines.append(
            f"{r['job']} {r['case']:13s} pf {a['per_frame']:5.1f} -> {b['per_frame']:5.1f}"
            f"  filt {a['filtered']:5.1f} -> {b['filtered']:5.1f}"
            f" ({a['filtered@1m']:5.1f} -> {b['filtered@1m']:5.1f})"
            f"  sm {a['smoothed']:5.1f} -> {b['smoothed']:5.1f}"
            f" ({a['smoothed@1m']:5.1f} -> {b['smoothed@1m']:5.1f})"
            f"  ttl {a['ttl']} -> {b['ttl']}" + "".join(f"  MISS: {m}" for m in r["misses"])
        )
    for side in cmp["means"]:
        m = cmp["means"][side]
        lines.append(f"{side} means over {cmp['runs']} runs: per_frame {m['per_frame']}, "
                     f"filtered {m['filtered']} ({m['filtered@1m']}), smoothed "
                     f"{m['smoothed']} ({m['smoothed@1m']})")  # fmt: skip
    lines.append(f"candidate runs below their inputs: {cmp['misses']} of {cmp['runs']}")
    return "\n".join(lines) + "\n"


def _check_result(p: Path, r: Any) -> None:
    """RhoTrackError unless ``r`` has the fields ``compare`` reads."""
    try:
        for case in r["cases"].values():
            _ = [float(case[t][k]) for t in ("per_frame", "filtered", "smoothed", "gps")
                 for k in ("PR@5m", "PR@1m")] + [int(case["filtered"]["ttl"])]  # fmt: skip
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise RhoTrackError(f"{p}: not a bench_faults result (no {e})") from None


def _load(folder: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for name in JOBS:
        p = folder / f"{name}.json"
        if p.exists():
            try:
                out[name] = json.loads(p.read_text())
            except ValueError as e:
                raise RhoTrackError(f"{p}: not a bench_faults result ({e})") from None
            _check_result(p, out[name])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, help="the candidate, calibrated for both cameras")
    ap.add_argument("--out", type=Path, required=True, help="folder for its runs")
    ap.add_argument("--baseline", type=Path, default=BASELINE,
                    help="bench_faults results of the checkpoint to beat")  # fmt: skip
    ap.add_argument("--workers", type=int, default=2, help="jobs side by side (one thread each)")
    ap.add_argument(
        "--keep",
        action="store_true",
        help="keep each case's log, result and smoother records (bench_smoother)",
    )
    a = ap.parse_args(argv)
    if a.workers < 1:
        ap.error(f"--workers {a.workers}: at least 1")
    try:
        check_candidate(a.checkpoint)
        baseline = _load(a.baseline)
        if not baseline:
            raise RhoTrackError(f"{a.baseline}: no P1.json ... P7.json to compare with")
        claim(a.out, a.checkpoint)
    except (RhoTrackError, OSError) as e:
        print(f"bench_pinhole_candidate: {e}", file=sys.stderr)
        return 2
    todo = [n for n in JOBS if not done(a.out / f"{n}.json", n)]
    print(f"{len(JOBS) - len(todo)} of {len(JOBS)} jobs done; running {', '.join(todo) or 'none'}",
          file=sys.stderr)  # fmt: skip
    failed = []
    with ThreadPoolExecutor(a.workers) as pool:
        futures = [pool.submit(run_job, n, a.checkpoint, a.out, a.keep) for n in todo]
        for i, f in enumerate(as_completed(futures)):
            name, rc, secs = f.result()
            print(f"[{i + 1}/{len(todo)}] {name} rc={rc} ({secs / 60:.1f} min; log "
                  f"{a.out / (name + '.log')})", file=sys.stderr)  # fmt: skip
            if rc:
                failed.append(name)
    try:
        cmp = compare(baseline, _load(a.out))
    except (RhoTrackError, OSError) as e:
        print(f"bench_pinhole_candidate: {e}", file=sys.stderr)
        return 2
    report = text(cmp, str(a.baseline), str(a.checkpoint))
    atomic_write_text(a.out / "against_baseline.txt", report)
    atomic_write_text(a.out / "comparison.json", json.dumps(cmp, indent=1) + "\n")
    print(report, end="")
    if failed:
        print(f"bench_pinhole_candidate: {', '.join(failed)} failed (see their logs)",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
