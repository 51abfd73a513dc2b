"""Trajectory metrics of ``rho-track report`` computed with evo (docs/ARCHITECTURE.md,
Metrics): absolute and relative pose errors of the SE(2) tracks as SE(3) trajectories
(z = 0, rotation about z), plus a consistency check of the tracks' own covariances.

- APE: per frame, translation (m) and rotation angle (deg) of ``truth^-1 * estimate``;
  no alignment by default (the map fixes the frame), ``align=True`` for evo's Umeyama
  SE(3) alignment without scale.
- RPE: the error of the relative motion between frame pairs ``10 m`` apart along the
  ground truth (evo's ``Unit.meters``, +-10 %) and between consecutive frames.
- Over the frames a track estimated (a gap joins its two sides). The GPS track has no
  orientation: its poses borrow the truth's, so its translation errors are those of its
  positions alone (exactly, for APE and RPE) and its rotation entries are None.
- Consistency: the normalized estimation error squared of the position,
  ``NEES = e^T P^-1 e`` (P the fix's east-north covariance); a consistent filter has a
  mean NEES of 2 and 95 % of its errors inside its 95 % ellipse (NEES < 5.991).

Statistics are evo's (rmse, mean, median, std, min, max) over the per-pair errors; several
logs are aggregated by joining their errors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PoseTrajectory3D
from numpy.typing import NDArray

from rho_track.geo import yaw_to_enu_angle

F64 = NDArray[np.float64]
CHI2_2DOF_95 = 5.991464547107979  # chi-square quantile, 2 degrees of freedom, p = 0.95
RPE_DISTANCE_M = 10.0
# name -> (pose relation, delta, unit)
_RELATIONS = {
    "ape_translation_m": (evo_metrics.PoseRelation.translation_part, None, None),
    "ape_rotation_deg": (evo_metrics.PoseRelation.rotation_angle_deg, None, None),
    "rpe_10m_translation_m": (
        evo_metrics.PoseRelation.translation_part, RPE_DISTANCE_M, evo_metrics.Unit.meters,
    ),
    "rpe_10m_rotation_deg": (
        evo_metrics.PoseRelation.rotation_angle_deg, RPE_DISTANCE_M, evo_metrics.Unit.meters,
    ),
    "rpe_frame_translation_m": (
        evo_metrics.PoseRelation.translation_part, 1.0, evo_metrics.Unit.frames,
    ),
    "rpe_frame_rotation_deg": (
        evo_metrics.PoseRelation.rotation_angle_deg, 1.0, evo_metrics.Unit.frames,
    ),
}  # fmt: skip
METRICS: tuple[str, ...] = tuple(_RELATIONS)
STATS = ("rmse", "mean", "median", "std", "min", "max")


def se2_trajectory(timestamps_ns: NDArray[np.int64], poses: F64) -> PoseTrajectory3D:
    """Pose2s ``[N x 3] (x_m, y_m, compass yaw_deg)`` as an evo trajectory: positions
    (x, y, 0), the rotation about z by ``radians(90 - yaw)`` (body x forward), timestamps
    in seconds."""
    p = np.asarray(poses, np.float64).reshape(-1, 3)
    half = 0.5 * np.asarray(yaw_to_enu_angle(p[:, 2]), np.float64)
    quat = np.column_stack([np.cos(half), np.zeros(len(p)), np.zeros(len(p)), np.sin(half)])
    xyz = np.column_stack([p[:, :2], np.zeros(len(p))])
    t = np.asarray(timestamps_ns, np.int64).astype(np.float64) * 1e-9
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=quat, timestamps=t)


@dataclass
class TrackErrors:
    """Per metric, evo's per-pair errors (joined over logs by ``join``)."""

    frames: int
    errors: dict[str, F64]
    position_only: bool = False
    aligned: bool = False

    def statistics(self) -> dict[str, Any]:
        out: dict[str, Any] = {"frames": self.frames, "aligned": self.aligned}
        for name in METRICS:
            e = self.errors.get(name)
            if e is None or (self.position_only and name.endswith("_deg")):
                out[name] = None
            else:
                out[name] = error_statistics(e)
        return out


def error_statistics(e: F64) -> dict[str, float] | None:
    """evo's statistics of an error array (None when empty)."""
    e = np.asarray(e, np.float64)
    if not len(e):
        return None
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
    }


def track_errors(
    est: F64,
    gt: F64,
    timestamps_ns: NDArray[np.int64],
    align: bool = False,
    position_only: bool = False,
) -> TrackErrors:
    """evo's APE and RPE of ``est`` against ``gt`` (both ``[N x 3]``, NaN = none) over
    the frames where both exist. ``position_only`` (GPS): est's yaw is ignored."""
    est = np.asarray(est, np.float64).copy()
    gt = np.asarray(gt, np.float64)
    if position_only:
        est[:, 2] = gt[:, 2]
    ok = np.isfinite(est).all(axis=1) & np.isfinite(gt).all(axis=1)
    n = int(ok.sum())
    out = TrackErrors(n, {}, position_only, align)
    if n < 2:
        return out
    ref = se2_trajectory(timestamps_ns[ok], gt[ok])
    traj = se2_trajectory(timestamps_ns[ok], est[ok])
    if align and not position_only:
        traj.align(ref, correct_scale=False)
    for name, (relation, delta, unit) in _RELATIONS.items():
        metric: evo_metrics.PE
        if delta is None:
            metric = evo_metrics.APE(relation)
        else:
            metric = evo_metrics.RPE(relation, delta, unit, all_pairs=False,
                                     pairs_from_reference=True)  # fmt: skip
        try:
            metric.process_data((ref, traj))
        except evo_metrics.MetricsException:  # no pair this far apart
            continue
        out.errors[name] = np.asarray(metric.error, np.float64)
    return out


def join(parts: Sequence[TrackErrors]) -> TrackErrors:
    """The errors of several logs as one set (statistics over all pairs)."""
    errors: dict[str, F64] = {}
    for name in METRICS:
        arrs = [p.errors[name] for p in parts if name in p.errors]
        if arrs:
            errors[name] = np.concatenate(arrs)
    return TrackErrors(
        sum(p.frames for p in parts), errors,
        all(p.position_only for p in parts), any(p.aligned for p in parts),
    )  # fmt: skip


def nees(est_xy: F64, gt_xy: F64, cov: F64) -> F64:
    """Per frame, ``e^T P^-1 e`` of the position error ``e`` with ``P`` ``[N x 2 x 2]``;
    NaN where the estimate, truth or covariance is missing or P is singular."""
    e = np.asarray(est_xy, np.float64)[:, :2] - np.asarray(gt_xy, np.float64)[:, :2]
    c = np.asarray(cov, np.float64).reshape(-1, 2, 2)
    out = np.full(len(e), np.nan)
    det = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] * c[:, 1, 0]
    ok = np.isfinite(e).all(axis=1) & np.isfinite(c).all(axis=(1, 2)) & (det > 0)
    inv = np.stack([c[ok, 1, 1], -c[ok, 0, 1], -c[ok, 1, 0], c[ok, 0, 0]], -1).reshape(-1, 2, 2)
    inv /= det[ok, None, None]
    out[ok] = np.einsum("ni,nij,nj->n", e[ok], inv, e[ok])
    return out


def consistency(values: F64) -> dict[str, Any] | None:
    """The share of errors inside the 95 % ellipse (%) and the mean NEES of per-frame
    NEES values (NaN ignored); None without any."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return None
    return {
        "frames": len(v),
        "inside_95_ellipse_percent": round(100.0 * float(np.mean(v < CHI2_2DOF_95)), 2),
        "mean_nees": round(float(np.mean(v)), 3),
        "median_nees": round(float(np.median(v)), 3),
    }
