"""Evaluation (``rho-track evaluate``): the paper's single-image protocol on a synthetic
dataset, per variation and per split, written as JSON + Markdown tables.

Each frame is localized alone on a tile centred on a simulated GPS prior (the truth plus a
uniform per-axis offset, fixed per frame by the seed), with ``num_rotations_eval`` rotations
(256 for the presets). Metrics: PR/OR/LatR/LonR at 1/3/5 and median errors
(rho_track.metrics). The "average degradation" row is the mean over the noisy variations
of (variation - clean), per column, as in the paper's robustness table.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from rho_track.errors import ConfigError
from rho_track.io_utils import atomic_write_text
from rho_track.learn.data import SampleConfig, TrainingSamples
from rho_track.metrics import markdown_table, summarize
from rho_track.model.checkpoint import load_checkpoint, shipped_checkpoint
from rho_track.model.pof import log_softmax_volume
from rho_track.model.rho import RhoModel, readout

EVAL_SEED = 12345  # the GPS-prior offsets of evaluation, the same for every model


@dataclass
class Prediction:
    log_probs: torch.Tensor  # [B,K,H,W] calibrated (temperature applied)
    gt_uvy: torch.Tensor  # [B,3] ground truth in tile pixels + yaw
    est_xyyaw: np.ndarray  # [B,3] world estimates
    gt_xyyaw: np.ndarray  # [B,3] world ground truth


def subset_indices(n: int, max_frames: int | None) -> list[int]:
    """Evenly spread, deterministic subset of a split."""
    if max_frames is None or max_frames >= n:
        return list(range(n))
    return np.linspace(0, n - 1, max_frames).round().astype(int).tolist()


def predict(
    model: RhoModel,
    dataset: str,
    split: str,
    variation: str,
    temperature: float = 1.0,
    max_frames: int | None = None,
    num_rotations: int | None = None,
    batch_size: int = 2,
    max_offset_m: float = 16.0,
    camera: str = "panorama",
    hfov_deg: float = 90.0,
    camera_heights: tuple[float, float] | None = None,
) -> Iterator[Prediction]:
    """Run the model over (a subset of) one split in one variation; ``camera="pinhole"``:
    on each frame's level front view of ``hfov_deg`` (a dashcam's), cut from its panorama,
    with the same priors. ``camera_heights`` ``(lo, hi)``: only the frames whose camera is
    that high above the ground (a dashcam's, a roof rig's)."""
    sc = SampleConfig(split, (variation,), max_offset_m, EVAL_SEED, True, camera=camera,
                      pinhole_hfov_deg=(hfov_deg, hfov_deg), pinhole_yaw_deg=0.0,
                      pinhole_tilt_deg=0.0)  # fmt: skip
    samples = TrainingSamples(dataset, model.cfg, sc)
    rows = np.arange(len(samples))
    if camera_heights is not None:
        h = np.asarray(samples.split.camera_height, np.float64)
        rows = rows[(h >= camera_heights[0]) & (h <= camera_heights[1])]
        if len(rows) == 0:
            raise ConfigError(
                f"{dataset} {split}: no frame with its camera {camera_heights[0]:g}-"
                f"{camera_heights[1]:g} m above the ground (it has {h.min():.2f}-{h.max():.2f})"
            )
    idx = rows[subset_indices(len(rows), max_frames)].tolist()
    loader = DataLoader(Subset(samples, idx), batch_size=batch_size, shuffle=False)
    res = model.cfg.bev_resolution_m
    model.eval()
    with torch.no_grad():
        for batch in loader:
            out = model({k: batch[k] for k in ("views", "K", "map")}, num_rotations=num_rotations)
            lp = log_softmax_volume(out["log_probs"] / temperature)
            est = readout(lp).numpy()
            origin = batch["tile_origin"].numpy()  # [B,2] world of tile pixel (0, 0)
            gt = batch["gt"].numpy()

            def to_world(uvy: np.ndarray, o: np.ndarray = origin) -> np.ndarray:
                return np.column_stack(
                    [o[:, 0] + uvy[:, 0] * res, o[:, 1] - uvy[:, 1] * res, uvy[:, 2]]
                )

            yield Prediction(lp, batch["gt"], to_world(est), to_world(gt))


def evaluate(
    checkpoint: str | os.PathLike[str] | None,
    dataset: str,
    splits: tuple[str, ...] = ("val",),
    variations: tuple[str, ...] = ("clean",),
    max_frames: int | None = None,
    num_rotations: int | None = None,
    progress: bool = True,
    camera: str = "panorama",
    hfov_deg: float = 90.0,
    camera_heights: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Metrics per split and variation: ``{split: {variation: summary}}`` plus config;
    ``camera="pinhole"``: of front pinhole views of ``hfov_deg``; ``camera_heights``: of
    the frames whose camera is that high (``predict``)."""
    shipped = shipped_checkpoint("pinhole" if camera == "pinhole" else "equirectangular")
    model, blob = load_checkpoint(checkpoint or shipped)  # a camera's own shipped model
    temp = float(blob.get("temperature", 1.0))
    if camera == "pinhole" and blob.get("temperature_pinhole") is not None:
        temp = float(blob["temperature_pinhole"])  # localize tempers pinhole frames with it
    results: dict[str, Any] = {}
    bar = None
    if progress:
        from rho_track._progress import progress_bar

        bar = progress_bar(len(splits) * len(variations), "evaluate", unit="set")
    for split in splits:
        results[split] = {}
        for var in variations:
            est, gt = [], []
            for p in predict(model, dataset, split, var, temp, max_frames, num_rotations,
                             camera=camera, hfov_deg=hfov_deg,
                             camera_heights=camera_heights):  # fmt: skip
                est.append(p.est_xyyaw)
                gt.append(p.gt_xyyaw)
            results[split][var] = summarize(np.concatenate(est), np.concatenate(gt))
            if bar is not None:
                bar.update(1)
        noisy = [v for v in variations if v != "clean"]
        if "clean" in variations and noisy:
            clean = results[split]["clean"]
            keys = [k for k in clean if "@" in k]
            results[split]["average degradation"] = {
                k: float(np.mean([results[split][v][k] - clean[k] for v in noisy])) for k in keys
            }
    if bar is not None:
        bar.close()
    return {
        "checkpoint": str(checkpoint) if checkpoint else f"shipped ({shipped.name})",
        "model": blob["config"]["name"],
        "temperature": temp,
        "num_rotations": num_rotations or blob["config"]["num_rotations_eval"],
        "max_frames": max_frames,
        "camera": camera if camera == "panorama" else f"pinhole {hfov_deg:g} deg",
        "camera_heights_m": list(camera_heights) if camera_heights is not None else None,
        "results": results,
    }


def write_report(res: dict[str, Any], out_dir: str | os.PathLike[str]) -> tuple[Path, Path]:
    out = Path(out_dir)
    j = atomic_write_text(out / "evaluation.json", json.dumps(res, indent=2) + "\n")
    lines = [
        f"# Evaluation of {res['model']} ({res['checkpoint']})",
        "",
        f"Camera: {res.get('camera', 'panorama')}"
        + (f", {h[0]:g}-{h[1]:g} m above the ground" if (h := res.get("camera_heights_m")) else "")
        + f"; K = {res['num_rotations']} rotations, "
        f"temperature {res['temperature']:.3f}, frames per set: {res['max_frames'] or 'all'}. "
        "Recall in %.",
        "",
    ]
    for split, rows in res["results"].items():
        lines += [f"## {split}", "", markdown_table(rows), ""]
        lines += [
            markdown_table(
                rows, ["LatR@1m", "LatR@3m", "LatR@5m", "LonR@1m", "LonR@3m", "LonR@5m"]
            ),
            "",
        ]
    m = atomic_write_text(out / "evaluation.md", "\n".join(lines))
    return j, m
