"""The smoother's settings on the records of real runs: each case smoothed again per variant.

The filter does not read the smoother's config, so a run's smoother inputs (the frame
records, the run's noise and odometry scale: ``SequentialEstimator.smooth``) smoothed
again with other settings give what ``localize`` would have written with them, without
running the model again. Record runs with bench_faults' ``--keep DIR`` (each case's log,
result and ``<case>.smoother.npz``), then compare:

    .venv/bin/python -m bench.bench_faults --region helsinki --camera pinhole --keep runs/P1
    .venv/bin/python -m bench.bench_smoother runs/P1 runs/P2 --out runs/smoother.json \\
        --variant old="robust=huber robust_k=1.345 mixture_start=top" --variant now=""

Per case and variant: smoothed PR@5m / PR@1m / OR@5deg and the share of its errors inside
the 95 % ellipse, next to the run's per-frame and filtered PR@5m; at the end per camera the
means, and the cases where the smoothed track is more than a point below the filtered one
("never worse" fails). A variant is a space-separated list of ``SmootherConfig`` overrides
(``tracking.smoother`` keys, e.g. ``robust=cauchy robust_k=1``; empty: the defaults).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from filters import SmootherConfig, VolumeMode
from filters.motion import OdometryNoise, SensorNoise
from rho_track.config import override
from rho_track.errors import RhoTrackError
from rho_track.io_utils import atomic_write_bytes, atomic_write_text
from rho_track.metrics import summarize
from rho_track.pipeline.report import read_result
from rho_track.pipeline.sequential import SequentialEstimator
from rho_track.pipeline.smoothing import FrameRecord, smooth_records
from rho_track.pipeline.trajectory_metrics import consistency, nees
from rho_track.statefile import dumps, loads
from sequences import open_log

# SmootherConfig: files written before the recorder left out the run's config still load
TYPES = (FrameRecord, VolumeMode, SmootherConfig, OdometryNoise, SensorNoise)
SUFFIX = ".smoother.npz"


@contextlib.contextmanager
def recording_smoother(path: Path | None) -> Iterator[None]:
    """While open, every ``SequentialEstimator.smooth`` writes its inputs to ``path`` (a
    state file: parsed, never executed); ``None``: records nothing."""
    if path is None:
        yield
        return
    orig = SequentialEstimator.smooth

    def smooth(self: SequentialEstimator) -> Any:
        state = {"records": list(self.records), "noise": self.config.noise,
                 "odometry_scale": float(self.odometry_scale())}  # fmt: skip
        atomic_write_bytes(path, dumps(state, TYPES))
        return orig(self)

    SequentialEstimator.smooth = smooth  # type: ignore[method-assign]
    try:
        yield
    finally:
        SequentialEstimator.smooth = orig  # type: ignore[method-assign]


def _row(est: np.ndarray, truth: np.ndarray, cov: np.ndarray | None) -> dict[str, Any]:
    ok = np.isfinite(est).all(axis=1) & np.isfinite(truth).all(axis=1)
    s = summarize(est[ok], truth[ok])
    out = {k: round(float(s[k]), 1) for k in ("PR@5m", "PR@1m", "OR@5deg")}
    if cov is not None:
        c = consistency(nees(est[ok], truth[ok], cov[ok]))
        out["inside95"] = c["inside_95_ellipse_percent"] if c else None
    return out


def resmooth(case: Path, variants: dict[str, list[str]]) -> dict[str, Any]:
    """One recorded case (``<case>.smoother.npz`` next to ``<case>.rho.mcap``) smoothed
    with each variant."""
    state = loads(case.read_bytes(), TYPES)
    name = case.name[: -len(SUFFIX)]
    res = read_result(case.with_name(name + ".rho.mcap"))
    camera = open_log(case.with_name(name + ".mcap"), decode_images=False).meta.camera_model
    truth = res.truth
    row: dict[str, Any] = {
        "scene": case.parent.name, "case": name, "camera": camera,
        **{k: _row(res.tracks[k], truth, None)["PR@5m"] for k in ("per_frame", "filtered", "gps")},
    }  # fmt: skip
    index = {int(t): i for i, t in enumerate(res.timestamps_ns)}
    for name, sets in variants.items():
        conf = override(SmootherConfig(), sets)
        out = smooth_records(state["records"], conf, state["noise"], state["odometry_scale"])
        est = np.full_like(truth, np.nan)
        cov = np.full((len(truth), 2, 2), np.nan)
        if out is not None:
            for t, p, c in zip(out.timestamps_ns, out.poses, out.covariances, strict=True):
                est[index[int(t)]] = p
                cov[index[int(t)]] = c[:2, :2]
        row[name] = _row(est, truth, cov)
    return row


def summary(rows: list[dict[str, Any]], names: list[str]) -> str:
    lines = ["| scene | case | per_frame | filtered | " + " | ".join(names) + " |",
             "|---|---|---|---|" + "---|" * len(names)]  # fmt: skip
    for r in rows:
        cells = [f"{r[n]['PR@5m']} / {r[n]['PR@1m']} / {r[n]['inside95']}" for n in names]
        lines.append(f"| {r['scene']} | {r['case']} | {r['per_frame']} | {r['filtered']} | "
                     + " | ".join(cells) + " |")  # fmt: skip
    lines += ["", "smoothed PR@5m / PR@1m / OR@5deg / inside the 95 % ellipse, means:"]
    for cam in sorted({str(r["camera"]) for r in rows}):
        sub = [r for r in rows if str(r["camera"]) == cam]
        for n in names:
            m = {k: np.mean([r[n][k] for r in sub if r[n][k] is not None])
                 for k in ("PR@5m", "PR@1m", "OR@5deg", "inside95")}  # fmt: skip
            means = " / ".join(f"{v:.1f}" for v in m.values())
            lines.append(f"- {cam} ({len(sub)} cases), {n}: {means}")
    for n in names:
        worse = [f"{r['scene']} {r['case']} ({r[n]['PR@5m']} < {r['filtered']})"
                 for r in rows if r[n]["PR@5m"] < r["filtered"] - 1]  # fmt: skip
        lines.append(f"- {n}: smoothed below filtered - 1 in {len(worse)} of {len(rows)}"
                     + (f": {', '.join(worse)}" if worse else ""))  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="folders written by bench_faults --keep")
    ap.add_argument("--variant", action="append", default=[], metavar='NAME="K=V ..."',
                    help="a named list of SmootherConfig overrides (repeatable)")  # fmt: skip
    ap.add_argument("--out", type=Path, help="the rows as JSON")
    a = ap.parse_args(argv)
    variants: dict[str, list[str]] = {}
    for v in a.variant or ["defaults="]:
        name, eq, sets = v.partition("=")
        if not eq or not name:
            ap.error(f'--variant {v!r}: NAME="key=value ..."')
        variants[name] = sets.split()
    cases = sorted(p for d in a.dirs for p in d.glob(f"*{SUFFIX}"))
    if not cases:
        ap.error(f"no {SUFFIX} files in {', '.join(map(str, a.dirs))} (bench_faults --keep)")
    rows = []
    try:
        for i, case in enumerate(cases):
            rows.append(resmooth(case, variants))
            print(f"[{i + 1}/{len(cases)}] {case.parent.name} {rows[-1]['case']}", file=sys.stderr)
    except RhoTrackError as e:
        print(f"bench_smoother: {e}", file=sys.stderr)
        return 2
    if a.out:
        atomic_write_text(a.out, json.dumps(rows, indent=1))
    print(summary(rows, list(variants)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
