"""Ground truth must be in the log's ENU frame ("map", REP 105; docs/ARCHITECTURE.md,
Sequence logs): a ground-truth topic in another frame, or, in a log placed without
metadata (sequences.log.origin), one whose positions are far from the GPS fixes, is
refused, never misread. :func:`ground_truth_refusal` says why; the reader then leaves the
topic out and records the reason in ``SequenceMeta.extra["ground_truth_refused"]``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from rho_track.geo import LocalFrame
from sequences.frame import SequenceMeta
from sequences.log.schema import AuxMsg, FixMsg, ImageMsg, PoseMsg

MAP_FRAME = "map"  # the frame_id of poses in the log's ENU frame
_CHECK_SAMPLES = 300  # ground-truth samples compared with GPS when there is no metadata
_MAX_OFFSET_M = 30.0  # ... refused when the median distance is above this (or 5 sigma)


def ground_truth_refusal(
    meta: SequenceMeta,
    topic: str,
    messages: Iterable[tuple[str, ImageMsg | AuxMsg]],
    max_gap_ns: int,
) -> str | None:
    """Why the ground truth on ``topic`` is refused, or None. ``messages``: the log's
    (role, record) of the ground_truth and gps roles in time order, read up to the first
    ground-truth pose when ``meta`` comes from the metadata (its frame alone is checked),
    else up to 300 poses, each compared with the fix nearest in time (within
    ``max_gap_ns``)."""
    source = meta.extra.get("origin_source")  # None: from the metadata
    limit = 1 if source is None else _CHECK_SAMPLES
    frames: set[str] = set()
    gt: list[PoseMsg] = []
    fixes: list[FixMsg] = []
    for role, m in messages:
        if role == "ground_truth" and isinstance(m, PoseMsg):
            frames.add(m.frame_id)
            gt.append(m)
            if len(gt) >= limit:
                break
        elif isinstance(m, FixMsg) and m.has_position:
            fixes.append(m)
    map_frame = meta.extra.get("map_frame", MAP_FRAME)
    other = sorted(frames - {map_frame})
    if other:
        return (
            f"ground truth {topic} is in frame {other[0]!r}, not the log's ENU frame {map_frame!r}"
        )
    if source is None or not gt or not fixes:
        return None
    med = _median_offset_m(meta, gt, fixes, max_gap_ns)
    if med is None:
        return None
    sig = [float(np.sqrt(np.mean(np.diag(f.covariance_enu)[:2]))) for f in fixes]
    sig_ok = [v for v in sig if np.isfinite(v)]
    max_offset = max(_MAX_OFFSET_M, 5.0 * float(np.median(sig_ok)) if sig_ok else 0.0)
    if med <= max_offset:
        return None
    where = "the first GPS fix" if source == "first_gps_fix" else "the given --origin"
    return (
        f"ground truth is {med:.0f} m (median) from the GPS fixes: its {map_frame!r} "
        f"frame is not centred at {where}; give that frame's origin with --origin LAT,LON"
    )


def _median_offset_m(
    meta: SequenceMeta, gt: list[PoseMsg], fixes: list[FixMsg], max_gap_ns: int
) -> float | None:
    """The median distance (m) of the ground-truth positions to the fix nearest in time,
    over the poses with a fix within ``max_gap_ns``; None when none has one."""
    fixes = sorted(fixes, key=lambda f: f.timestamp_ns)
    ft = np.array([f.timestamp_ns for f in fixes], np.int64)
    gt_t = np.array([g.timestamp_ns for g in gt], np.int64)
    j = _nearest(ft, gt_t)
    close = np.abs(ft[j] - gt_t) <= max_gap_ns
    if not close.any():
        return None
    enu = LocalFrame(meta.origin_lat, meta.origin_lon)
    lat = np.array([fixes[i].lat for i in j[close]])
    lon = np.array([fixes[i].lon for i in j[close]])
    fxy = np.asarray(enu.to_enu_xy(lat, lon), np.float64).reshape(-1, 2)
    gxy = np.array([g.pose[:2] for g in gt])[close]
    return float(np.median(np.hypot(*(gxy - fxy).T)))


def _nearest(sorted_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the element of ``sorted_t`` nearest to each ``t`` (the earlier on a tie)."""
    j = np.clip(np.searchsorted(sorted_t, t), 0, len(sorted_t) - 1)
    prev = np.maximum(j - 1, 0)
    earlier = np.abs(sorted_t[prev] - t) <= np.abs(sorted_t[j] - t)
    return np.where(earlier, prev, j)
