"""Localization metrics (docs/ARCHITECTURE.md, Metrics; OrienterNet / RHO definitions).

Position error: Euclidean distance (m). Heading error: circular |delta| in [0, 180] deg.
PR@X m / OR@X deg: 100 x fraction of frames with error strictly below X. Lateral and
longitudinal errors: the position error rotated into the ground-truth camera frame
(longitudinal along the heading, lateral across it); ``ahead_m`` is the longitudinal error
signed (positive: the estimate is ahead of the camera).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rho_track.geo import yaw_error, yaw_to_direction

THRESHOLDS = (1, 3, 5)
RECALL_KEYS: tuple[str, ...] = (
    *(f"PR@{t}m" for t in THRESHOLDS),
    *(f"OR@{t}deg" for t in THRESHOLDS),
)  # the recall columns of every table, in order


def pose_errors(est: ArrayLike, gt: ArrayLike) -> dict[str, np.ndarray]:
    """Per-frame errors of ``[N,3] (x, y, yaw_deg)`` estimates against ground truth."""
    e = np.asarray(est, np.float64).reshape(-1, 3)
    g = np.asarray(gt, np.float64).reshape(-1, 3)
    d = e[:, :2] - g[:, :2]
    fwd = yaw_to_direction(g[:, 2])
    ahead = np.sum(d * fwd, axis=1)
    lat = np.abs(d[:, 0] * fwd[:, 1] - d[:, 1] * fwd[:, 0])
    return {
        "position_m": np.hypot(d[:, 0], d[:, 1]),
        "yaw_deg": yaw_error(e[:, 2], g[:, 2]),
        "lateral_m": lat,
        "longitudinal_m": np.abs(ahead),
        "ahead_m": ahead,  # signed longitudinal: > 0 ahead of the camera, < 0 behind
    }


def recall(errors: ArrayLike, thresholds: tuple[float, ...] = THRESHOLDS) -> list[float]:
    err = np.asarray(errors, np.float64)
    if err.size == 0:
        return [float("nan")] * len(thresholds)
    return [float(100.0 * np.mean(err < t)) for t in thresholds]


def summarize(est: ArrayLike, gt: ArrayLike) -> dict[str, Any]:
    """The recall table row of one set of frames."""
    e = pose_errors(est, gt)
    out: dict[str, Any] = {"frames": int(e["position_m"].size)}
    for name, key, unit in (
        ("PR", "position_m", "m"),
        ("OR", "yaw_deg", "deg"),
        ("LatR", "lateral_m", "m"),
        ("LonR", "longitudinal_m", "m"),
    ):
        for t, r in zip(THRESHOLDS, recall(e[key]), strict=True):
            out[f"{name}@{t}{unit}"] = r
    out["median_position_error_m"] = (
        float(np.median(e["position_m"])) if e["position_m"].size else float("nan")
    )
    out["median_yaw_error_deg"] = (
        float(np.median(e["yaw_deg"])) if e["yaw_deg"].size else float("nan")
    )
    out["ate_m"] = (
        float(np.sqrt(np.mean(e["position_m"] ** 2))) if e["position_m"].size else float("nan")
    )
    return out


def time_to_localize(position_errors: ArrayLike, threshold_m: float = 5.0) -> int:
    """First frame index after which the error stays below the threshold; -1 if never."""
    err = np.asarray(position_errors, np.float64)
    bad = np.nonzero(~(err < threshold_m))[0]
    if bad.size == 0:
        return 0
    last = int(bad[-1])
    return last + 1 if last + 1 < err.size else -1


def _cell(v: Any) -> str:
    return "-" if v is None else f"{v:.2f}"


def markdown_table(rows: dict[str, dict[str, Any]], keys: list[str] | None = None) -> str:
    """A Markdown table: one row per entry of ``rows``, columns ``keys``."""
    keys = keys or list(RECALL_KEYS)
    head = "| | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys) + "\n"
    body = "".join(
        f"| {name} | " + " | ".join(_cell(r.get(k, float("nan"))) for k in keys) + " |\n"
        for name, r in rows.items()
    )
    return head + body
