"""Calibration (``rho-track calibrate``): fit one temperature on validation data so that a
model's fused volume is an honest likelihood for the filters. With ``camera="pinhole"`` the
temperature of pinhole frames (``temperature_pinhole``): fitted on each validation frame's
level front view at each FoV of ``hfovs``, the panorama temperature kept.

The calibrated volume is ``log_softmax(log_probs / T)``. T minimizes the mean NLL of the
ground-truth pose (trilinear, circular in yaw) over the validation frames (golden-section
search over log T). Reported before/after: the NLL and the coverage of the 50 % and 90 %
highest-density regions (HDR): the ground truth is inside the alpha-HDR when the mass of
the cells more probable than its own cell is below alpha (ideal coverage: alpha).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch

from rho_track._logger import logger
from rho_track._progress import progress_bar
from rho_track.errors import ConfigError
from rho_track.learn.evaluate import predict
from rho_track.model.checkpoint import (
    CALIBRATION_KEYS,
    load_checkpoint,
    save_checkpoint,
    shipped_checkpoint,
    uncalibrated,
)
from rho_track.model.pof import log_softmax_volume
from rho_track.model.rho import sample_volume


def _nll(vols: list[torch.Tensor], gts: list[torch.Tensor], temp: float) -> float:
    total, n = 0.0, 0
    for v, g in zip(vols, gts, strict=True):
        lp = log_softmax_volume(v.float() / temp)
        total += float(-sample_volume(lp, g).sum())
        n += g.shape[0]
    return total / max(n, 1)


def hdr_coverage(
    vols: list[torch.Tensor],
    gts: list[torch.Tensor],
    temp: float,
    alphas: tuple[float, ...] = (0.5, 0.9),
) -> dict[str, float]:
    hits = dict.fromkeys(alphas, 0)
    n = 0
    for v, g in zip(vols, gts, strict=True):
        p = log_softmax_volume(v.float() / temp).exp()
        b, k, h, w = p.shape
        for i in range(b):
            u = round(float(g[i, 0].clamp(0, w - 1)))
            vv = round(float(g[i, 1].clamp(0, h - 1)))
            kk = round(float(g[i, 2]) % 360.0 * k / 360.0) % k
            pg = p[i, kk, vv, u]
            above = float(p[i][p[i] > pg].sum())
            for a in alphas:
                hits[a] += int(above < a)
            n += 1
    return {f"HDR{int(a * 100)}": 100.0 * hits[a] / max(n, 1) for a in alphas}


def fit_temperature(
    vols: list[torch.Tensor],
    gts: list[torch.Tensor],
    lo: float = 0.05,
    hi: float = 20.0,
    iters: int = 40,
) -> float:
    """Golden-section search of the NLL over log T in [log lo, log hi]."""
    a, b = math.log(lo), math.log(hi)
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = _nll(vols, gts, math.exp(c)), _nll(vols, gts, math.exp(d))
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = _nll(vols, gts, math.exp(c))
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = _nll(vols, gts, math.exp(d))
    return math.exp((a + b) / 2)


def calibrate(
    checkpoint: str | os.PathLike[str] | None,
    dataset: str,
    out: str | os.PathLike[str] | None = None,
    variations: tuple[str, ...] = ("clean",),
    max_frames: int | None = 120,
    num_rotations: int | None = None,
    camera: str = "panorama",
    hfovs: tuple[float, ...] = (60.0, 90.0, 120.0),
) -> dict[str, Any]:
    """Fit the temperature on the validation split and write it into the checkpoint."""
    shipped = shipped_checkpoint("pinhole" if camera == "pinhole" else "equirectangular")
    model, blob = load_checkpoint(checkpoint or shipped)  # a camera's own shipped model
    vols: list[torch.Tensor] = []
    gts: list[torch.Tensor] = []
    views = [(camera, h) for h in hfovs] if camera == "pinhole" else [(camera, 90.0)]
    sets = [(v, c, h) for v in variations for c, h in views]
    with progress_bar(len(sets), "calibrate", unit="set") as bar:
        for var, cam, hfov in sets:
            per_set = None if max_frames is None else max(1, max_frames // len(sets))
            for p in predict(model, dataset, "val", var, 1.0, per_set, num_rotations,
                             camera=cam, hfov_deg=hfov):  # fmt: skip
                vols.append(p.log_probs.half())  # memory: K x H x W per frame
                gts.append(p.gt_uvy)
            bar.update(1)
    before = {"temperature": 1.0, "nll": _nll(vols, gts, 1.0), **hdr_coverage(vols, gts, 1.0)}
    t = fit_temperature(vols, gts)
    after = {"temperature": t, "nll": _nll(vols, gts, t), **hdr_coverage(vols, gts, t)}
    report = {
        "frames": sum(g.shape[0] for g in gts),
        "variations": list(variations),
        "before": before,
        "after": after,
    }
    info = dict(blob.get("info", {}))
    target = Path(out) if out is not None else Path(checkpoint) if checkpoint else None
    if target is None:
        raise ConfigError("calibrating the shipped checkpoint needs an explicit --out path")
    info[CALIBRATION_KEYS[camera]] = report
    if camera == "pinhole":
        if "panorama" in uncalibrated(info):
            logger.warning(
                "%s: its panoramas' temperature is not calibrated (%.3g); pinhole logs "
                "scale their relocalization thresholds by it over the pinhole one: "
                "calibrate it first (--camera panorama, --variations all)",
                checkpoint or shipped, blob["temperature"],
            )  # fmt: skip
        report["hfovs"] = list(hfovs)
        save_checkpoint(target, model, blob["temperature"], info, temperature_pinhole=t)
    else:
        save_checkpoint(target, model, t, info, blob.get("temperature_pinhole"))
    report["checkpoint"] = str(target)
    return report
