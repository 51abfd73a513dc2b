"""Fault benchmark of the sequential layer: per_frame / filtered / smoothed / GPS
recall on rendered sequences under the faults real sequences have.

One trajectory per region is rendered once (512 x 256 panoramas, the training size) from a
bundled map: the Helsinki held-out region (east of ``heldout_x_min``, never in training)
and ``bavaria_small`` (a map the model never saw). Each case edits that log's sensors, or
renders a variation of its images, and is localized with the shipped checkpoint and the
default ``localize`` settings:

    clean        the synthetic GPS (drifting 5-10 m bias, white noise, rare outliers) and VO
    no_odom      the same log without /odom
    gps_jump     fixes of frames [40, 80) moved 100 m east or west (into the map)
    gps_jump_500 the same, 500 m (a multipath jump beyond any search tile; not in the
                 default cases: ``--cases gps_jump_500``)
    gps_dropout  no fix on frames [40, 70)
    gps_drift    an extra bias growing linearly to 20 m (north-east) over frames [30, 90)
    odom_scale   odometry with +10 % scale error and 0.5 deg/frame heading drift
    kidnap       at frame 60 the camera jumps to a pose ~150 m away (on this trajectory or
                 another of the scene); odometry sees one ordinary step, GPS is honest
    night, motion_blur   the image variations (sequences.variations), sensors as clean

Per case and track: PR@1m, PR@5m, OR@5deg, time to localize (frames), PR@5m from the fault
on (``after``), the median signed error along the camera's heading over the frames within
5 m (``ahead_m``: > 0 ahead of the camera, < 0 behind: a model's or a filter's bias), for
the filtered and smoothed tracks the consistency of their covariance (the share of errors
inside the 95 % ellipse, ``inside95``, and the mean NEES: 95 % and 2 when honest), and
for the GPS faults the largest displacement of the filtered track toward the faulty GPS
(``toward_gps_m``); for the kidnapping the frames until the filtered
error is back below 5 m; for clean, the lag check (median filtered / smoothed error against
the same, previous and next frame's truth).

    .venv/bin/python -m bench.bench_faults --region helsinki --out runs/faults_helsinki.json
    .venv/bin/python -m bench.bench_faults --region bavaria_small --out runs/faults_bavaria.json
    .venv/bin/python -m bench.bench_faults --table runs/faults_*.json

``--camera pinhole``: the same trajectories seen by a dashcam instead (640 x 480, 90 deg,
1.5 m above the ground, ``sequences.synth.render.PinholeCamera``), rendered directly.
``--route feature_poor``: trajectories only where buildings cover at most 3 % of the map
within 30 m (wide roads, parks, the harbour and railway areas, outskirts). ``--keep DIR``:
each case's log, result and the smoother's inputs stay in DIR (``bench.bench_smoother``
smooths them again with other settings).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bench.bench_smoother import recording_smoother
from rho_track.config import override
from rho_track.errors import ConfigError, RhoTrackError
from rho_track.geo import between, compose
from rho_track.io_utils import atomic_write_text
from rho_track.metrics import pose_errors, summarize, time_to_localize
from rho_track.osm.classes import AREAS
from rho_track.pipeline.keys import REPORT_TRACKS
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.report import read_result
from rho_track.pipeline.trajectory_metrics import consistency, nees
from sequences import LogWriter
from sequences.frame import Frame, GpsFix
from sequences.synth import SynthConfig, SynthScene, plan_sequence
from sequences.synth.dataset import DatasetConfig, heldout_x_min
from sequences.synth.render import PinholeCamera
from sequences.synth.sequence import SequencePlan, make_frame, sequence_meta

CASES = (
    "clean", "no_odom", "gps_jump", "gps_dropout", "gps_drift", "odom_scale", "kidnap",
    "night", "motion_blur",
)  # fmt: skip
EXTRA_CASES = ("gps_jump_500",)
JUMP_M = {"gps_jump": 100.0, "gps_jump_500": 500.0}
FAULT_START = {"gps_jump": 40, "gps_jump_500": 40, "gps_dropout": 40, "gps_drift": 30,
               "kidnap": 60}  # fmt: skip
TRACKS = REPORT_TRACKS  # "gps": the report's fix track
KIDNAP_AT, KIDNAP_M = 60, 150.0


POOR_RADIUS_M, POOR_MAX_SHARE = 30.0, 0.03  # --route feature_poor
DASHCAM_HEIGHT_M = 1.5  # --camera pinhole: a car's dashcam (a roof rig: --camera-height 2.4)


def building_share(scene: SynthScene, radius_m: float) -> Callable[[np.ndarray], np.ndarray]:
    """The share of the map's cells within a ``radius_m`` square of each point that are
    buildings (0 to 1), as a function of ``[N, 2]`` ENU points."""
    g = scene.map.grid
    building = (scene.map.canvas[0] == AREAS.index("building") + 1).astype(np.float32)
    r = max(1, round(radius_m / g.resolution))
    share = cv2.blur(building, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_CONSTANT)

    def at(pts: np.ndarray) -> np.ndarray:
        uv = np.round(g.world_to_pixel(np.asarray(pts)[:, :2])).astype(int)
        u = np.clip(uv[:, 0], 0, g.width - 1)
        v = np.clip(uv[:, 1], 0, g.height - 1)
        return np.asarray(share[v, u], np.float64)

    return at


def _scene(
    region: str, camera: str = "panorama", route: str = "any", height_m: float | None = None
) -> SynthScene:
    """The region's scene; ``route`` ``feature_poor``: trajectories only where at most
    POOR_MAX_SHARE of the map within POOR_RADIUS_M is buildings (wide roads, parks, the
    harbour and railway areas, outskirts), where a volume says where across the road the
    camera is, not where along it. ``height_m``: the camera's height above the ground
    (default: a dashcam's DASHCAM_HEIGHT_M for ``pinhole``, the synth's range for panoramas);
    the trajectory is the same at any height."""
    cfg = SynthConfig(512, 256)
    if camera == "pinhole":
        cfg = dataclasses.replace(cfg, pinhole=PinholeCamera(640, 480, 90.0))
        height_m = DASHCAM_HEIGHT_M if height_m is None else height_m
    if height_m is not None:
        traj = dataclasses.replace(cfg.trajectory, camera_height_m=(height_m, height_m))
        cfg = dataclasses.replace(cfg, trajectory=traj)
    scene = SynthScene.build(region, 0, cfg)
    x_min = heldout_x_min(scene, DatasetConfig()) if region == "helsinki" else -np.inf
    share = building_share(scene, POOR_RADIUS_M)
    poor = route == "feature_poor"

    def keep(pts: np.ndarray) -> np.ndarray:
        ok = np.asarray(pts[:, 0] >= x_min)
        return ok & (share(pts) <= POOR_MAX_SHARE) if poor else ok

    return scene.restricted(keep) if poor or region == "helsinki" else scene


def _moved_fix(scene: SynthScene, fix: GpsFix, dxy: np.ndarray) -> GpsFix:
    xy = np.asarray(fix.xy) + dxy
    lat, lon, alt = scene.map.frame.from_enu(xy[0], xy[1], 0.0)
    return dataclasses.replace(
        fix, lat=float(lat), lon=float(lon), alt=float(alt), xy=(float(xy[0]), float(xy[1]))
    )


class CaseError(Exception):
    """A case that cannot be built on this region (reported, the others go on)."""


def _kidnap_frames(scene: SynthScene, plans: list[SequencePlan], n: int) -> list[Frame]:
    """Frames [0, KIDNAP_AT) of the first plan, then frames of the plan (this one or
    another of the scene) starting at the pose nearest to KIDNAP_M from frame KIDNAP_AT-1,
    re-timed to follow on, with one ordinary odometry step across the jump."""
    a = plans[0]
    here = a.trajectory.poses[KIDNAP_AT - 1, :2]
    best: tuple[float, int, int] | None = None  # (|dist - KIDNAP_M|, plan, frame)
    for p_i, p in enumerate(plans):
        last = len(p.trajectory.poses) - (n - KIDNAP_AT)
        first = KIDNAP_AT + 20 if p_i == 0 else 0
        for j in range(first, last):
            d = abs(float(np.hypot(*(p.trajectory.poses[j, :2] - here))) - KIDNAP_M)
            if best is None or d < best[0]:
                best = (d, p_i, j)
    if best is None or best[0] > 50.0:
        raise CaseError("no pose of the planned trajectories is 100-200 m from the kidnap point")
    b, j = plans[best[1]], best[2]
    odom_a, odom_b = a.odom.poses, b.odom.poses
    jump = compose(odom_a[KIDNAP_AT - 1], between(odom_a[KIDNAP_AT - 2], odom_a[KIDNAP_AT - 1]))
    odom_after = compose(jump, between(odom_b[j], odom_b))  # re-anchored after the jump
    ts_a, ts_b = a.trajectory.timestamps_ns, b.trajectory.timestamps_ns
    shift = int(ts_b[j]) - int(ts_a[KIDNAP_AT - 1] + (ts_a[KIDNAP_AT - 1] - ts_a[KIDNAP_AT - 2]))
    out: list[Frame] = [make_frame(scene, a, k) for k in range(KIDNAP_AT)]
    for k in range(KIDNAP_AT, n):
        i = j + k - KIDNAP_AT
        f = make_frame(scene, b, i)
        t = int(ts_b[i]) - shift
        gps = dataclasses.replace(f.gps, timestamp_ns=t) if f.gps is not None else None
        out.append(dataclasses.replace(f, index=k, timestamp_ns=t, gps=gps, odom=odom_after[i]))
    return out


def jump_direction(scene: SynthScene, plan: SequencePlan) -> np.ndarray:
    """East or west, whichever points into the map from the trajectory (the Helsinki
    held-out region is the map's eastern edge)."""
    x0, _, x1, _ = scene.map.grid.extent
    x = float(np.mean(plan.trajectory.poses[:, 0]))
    return np.array([1.0, 0.0]) if x1 - x > x - x0 else np.array([-1.0, 0.0])


def case_frames(scene: SynthScene, plans: list[SequencePlan], case: str, n: int) -> Iterator[Frame]:
    plan = plans[0]
    if case == "kidnap":
        yield from _kidnap_frames(scene, plans, n)
        return
    variation = {"night": "night", "motion_blur": "mb"}.get(case, "clean")
    odom = plan.odom.poses
    if case == "odom_scale":
        inc = between(plan.trajectory.poses[:-1], plan.trajectory.poses[1:])
        inc[:, :2] *= 1.10
        inc[:, 2] += 0.5
        odom = np.zeros_like(plan.trajectory.poses)
        for k in range(1, len(odom)):
            odom[k] = compose(odom[k - 1], inc[k - 1])
    for k in range(n):
        f = make_frame(scene, plan, k, variation)
        gps = f.gps
        if gps is not None and case in JUMP_M and 40 <= k < 80:
            gps = _moved_fix(scene, gps, JUMP_M[case] * jump_direction(scene, plan))
        elif case == "gps_dropout" and 40 <= k < 70:
            gps = None
        elif gps is not None and case == "gps_drift" and k >= 30:
            ramp = min((k - 30) / 60.0, 1.0) * 20.0
            gps = _moved_fix(scene, gps, ramp * np.array([np.sqrt(0.5), np.sqrt(0.5)]))
        od = None if case == "no_odom" else odom[k].copy()
        yield dataclasses.replace(f, gps=gps, odom=od)


def evaluate_case(result: Path, case: str, jump: np.ndarray) -> dict[str, Any]:
    r = read_result(result)
    gt = r.truth
    tracks = {k: r.tracks[k] for k in TRACKS if k in r.tracks}  # "gps": report's fix track
    start = FAULT_START.get(case, 0)
    row: dict[str, Any] = {}
    for k, est in tracks.items():
        s = summarize(est, gt)
        pe = pose_errors(est, gt)
        err = pe["position_m"]
        after = summarize(est[start:], gt[start:])
        near = pe["ahead_m"][err < 5.0]
        row[k] = {
            "PR@1m": s["PR@1m"], "PR@5m": s["PR@5m"],
            "OR@5deg": s["OR@5deg"] if k != "gps" else None,
            "ttl": time_to_localize(err), "PR@5m_after": after["PR@5m"],
            "ahead_m": float(np.median(near)) if near.size else None,
        }  # fmt: skip
        cov = r.covariance.get(k) if k in ("filtered", "smoothed") else None
        cons = consistency(nees(est, gt, cov)) if cov is not None else None
        if cons is not None:  # how honest the track's covariance is
            row[k]["inside95"] = cons["inside_95_ellipse_percent"]
            row[k]["mean_nees"] = cons["mean_nees"]
    f = tracks["filtered"]
    if case in JUMP_M:
        d = (f[40:80, :2] - gt[40:80, :2]) @ jump  # the jump is JUMP_M[case] along ``jump``
        row["toward_gps_m"] = float(np.nanmax(d))
    if case == "gps_drift":
        dirn = np.array([np.sqrt(0.5), np.sqrt(0.5)])
        row["toward_gps_m"] = float(np.nanmax((f[30:, :2] - gt[30:, :2]) @ dirn))
    if case == "kidnap":
        err = pose_errors(f, gt)["position_m"][KIDNAP_AT:]
        ok = np.nonzero(err < 5.0)[0]
        row["kidnap_recovery_frames"] = int(ok[0]) if ok.size else -1
    if case == "clean":
        lag = {}
        for k in ("filtered", "smoothed"):
            e = tracks[k][1:-1, :2]
            lag[k] = {
                name: float(np.nanmedian(np.hypot(*(e - g).T)))
                for name, g in (("same", gt[1:-1, :2]), ("prev", gt[:-2, :2]), ("next", gt[2:, :2]))
            }
        row["lag"] = lag
    row["counts"] = r.summary.get("counts", {})
    row["frames_per_s"] = r.summary.get("timings_s", {}).get("frames_per_s")
    return row


def run_region(
    region: str,
    n: int,
    sequence: int,
    cases: list[str],
    progress: Callable[[str], None],
    save: Callable[[dict[str, Any]], None] = lambda r: None,
    config: LocalizeConfig | None = None,
    checkpoint: Path | None = None,
    camera: str = "panorama",
    route: str = "any",
    height_m: float | None = None,
    keep: Path | None = None,
) -> dict[str, Any]:
    """Every case on one region; ``save`` gets the results after each case.
    ``checkpoint``: a model other than the shipped one (a candidate before shipping);
    ``route``: ``any`` or ``feature_poor``; ``height_m``: the camera's height (``_scene``);
    ``keep``: a folder that keeps each case's log, result and smoother inputs
    (``<case>.mcap``, ``<case>.rho.mcap``, ``<case>.smoother.npz``: bench.bench_smoother)
    instead of a temporary one."""
    scene = _scene(region, camera, route, height_m)
    plans = [plan_sequence(scene, sequence, 2 * n)]
    for i in range(1, 8):  # the kidnap's targets: the plans this scene admits
        try:
            plans.append(plan_sequence(scene, sequence + i, 2 * n))
        except ConfigError:  # e.g. no feature-poor road for a drive on a small map
            continue
    plan = plans[0]
    jump = jump_direction(scene, plan)
    cfg = config or LocalizeConfig()
    if cfg.odometry == "auto":  # no_odom means the motion model alone (--set odometry=vo: VO)
        cfg = dataclasses.replace(cfg, odometry="log")
    loc = Localizer(region, cfg, checkpoint)
    out: dict[str, Any] = {
        "region": region + (f" ({camera})" if camera != "panorama" else "")
        + (", feature-poor" if route == "feature_poor" else ""),
        "camera": camera, "route": route, "frames": n, "sequence": sequence,
        "building_share_median": float(np.median(building_share(scene, POOR_RADIUS_M)(
            plan.trajectory.poses[:n]))),
        "travel_mode": plan.trajectory.travel_mode, "speed_mps": float(plan.trajectory.speed_mps),
        "checkpoint": str(checkpoint) if checkpoint is not None else "shipped",
        "camera_height_m": float(plan.trajectory.camera_height_m), "cases": {},
    }  # fmt: skip
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    with (
        contextlib.nullcontext(str(keep)) if keep is not None else tempfile.TemporaryDirectory()
    ) as tmp:
        for case in cases:
            t0 = time.perf_counter()
            log = Path(tmp) / f"{case}.mcap"
            meta = sequence_meta(scene, plan, case, f"faults-{region}-{case}")
            try:
                with LogWriter(log, meta) as w:
                    for f in case_frames(scene, plans, case, n):
                        w.write(f)
            except CaseError as e:
                out.setdefault("skipped", {})[case] = str(e)
                progress(f"{region} {case}: skipped ({e})")
                continue
            res = Path(tmp) / f"{case}.rho.mcap"
            with recording_smoother(Path(tmp) / f"{case}.smoother.npz" if keep else None):
                loc.run(log, res)
            out["cases"][case] = evaluate_case(res, case, jump)
            progress(f"{region} {case}: {time.perf_counter() - t0:.0f} s")
            save(out)
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    return f"{v:.1f}" if isinstance(v, float) else str(v)


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| region | case | track | PR@1m | PR@5m | OR@5deg | time to localize "
        "| PR@5m from the fault on | inside 95 % ellipse | mean NEES |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    notes = []
    for res in results:
        for case, row in res["cases"].items():
            for k in TRACKS:
                t = row[k]
                after = _fmt(t["PR@5m_after"]) if case in FAULT_START else "-"
                lines.append(
                    f"| {res['region']} | {case} | {k} | {_fmt(t['PR@1m'])} | {_fmt(t['PR@5m'])} "
                    f"| {_fmt(t['OR@5deg'])} | {t['ttl']} | {after} "
                    f"| {_fmt(t.get('inside95'))} | {_fmt(t.get('mean_nees'))} |"
                )
            if "toward_gps_m" in row:
                notes.append(f"- {res['region']} {case}: the filtered track moved at most "
                             f"{row['toward_gps_m']:.1f} m toward the faulty GPS")  # fmt: skip
            if "kidnap_recovery_frames" in row:
                notes.append(f"- {res['region']} kidnap: filtered back within 5 m "
                             f"{row['kidnap_recovery_frames']} frames after the jump")  # fmt: skip
            if "lag" in row:
                for k, v in row["lag"].items():
                    notes.append(f"- {res['region']} clean, {k} median error against the same / "
                                 f"previous / next frame's truth: {v['same']:.2f} / "
                                 f"{v['prev']:.2f} / {v['next']:.2f} m")  # fmt: skip
            if row.get("frames_per_s"):
                notes.append(
                    f"- {res['region']} {case}: localize {row['frames_per_s']:.2f} frames/s"
                )
    return "\n".join([*lines, "", *notes])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--region", default="helsinki")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--sequence", type=int, default=100)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--checkpoint", type=Path, help="a model other than the shipped one")
    ap.add_argument("--camera", choices=("panorama", "pinhole"), default="panorama")
    ap.add_argument("--route", choices=("any", "feature_poor"), default="any",
                    help="feature_poor: trajectories where buildings cover at most "
                    f"{100 * POOR_MAX_SHARE:g} %% within {POOR_RADIUS_M:g} m")  # fmt: skip
    ap.add_argument("--camera-height", type=float, metavar="M",
                    help="the camera's height above the ground (pinhole default "
                    f"{DASHCAM_HEIGHT_M:g} m, a dashcam's; panoramas: the synth's "
                    "range)")  # fmt: skip
    ap.add_argument("--table", nargs="+", type=Path, help="print the table of result files")
    ap.add_argument("--keep", type=Path, metavar="DIR",
                    help="keep each case's log, result and smoother inputs in DIR "
                    "(python -m bench.bench_smoother re-smooths them)")  # fmt: skip
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="LocalizeConfig override, as localize --set")  # fmt: skip
    a = ap.parse_args(argv)
    if a.table:
        results = []
        for p in a.table:
            try:
                results.append(json.loads(p.read_text()))
            except (OSError, ValueError) as e:  # exit 2 with one line, not a traceback
                ap.error(f"--table {p}: {e.strerror if isinstance(e, OSError) else e}")
        print(table(results))
        return 0
    if a.camera_height is not None and not 0.3 <= a.camera_height <= 10.0:
        ap.error(f"--camera-height {a.camera_height:g}: a camera 0.3-10 m above the ground")
    cases = a.cases.split(",")
    bad = sorted(set(cases) - set(CASES) - set(EXTRA_CASES))
    if bad:
        print(f"unknown case(s) {', '.join(bad)} (known: {', '.join(CASES)})", file=sys.stderr)
        return 2
    machine = f"{platform.processor() or platform.machine()}, {platform.python_version()}"

    def save(r: dict[str, Any]) -> None:
        if a.out:
            a.out.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(a.out, json.dumps({**r, "machine": machine}, indent=1))

    try:
        cfg = override(LocalizeConfig(), a.set)
    except RhoTrackError as e:
        print(f"bench_faults: {e}", file=sys.stderr)
        return 2
    try:
        res = run_region(
            a.region,
            a.frames,
            a.sequence,
            cases,
            lambda s: print(s, flush=True),
            save,
            cfg,
            a.checkpoint,
            a.camera,
            a.route,
            a.camera_height,
            a.keep,
        )
    except RhoTrackError as e:
        print(f"bench_faults: {e}", file=sys.stderr)
        return 2
    save(res)
    print(table([res]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
