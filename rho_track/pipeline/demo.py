"""The main job on bundled defaults: ``rho-track demo``.

1. Render a seeded synthetic sequence (``DemoConfig``: 150 frames, 512 x 256 panoramas, the
   synthetic-sequences GPS and odometry noise) from the bundled Helsinki map, inside the
   held-out region the training dataset keeps out of training (the eastern 20 % of the road
   network, ``sequences.synth.dataset``), and write it as an MCAP log.
2. Localize it with the shipped checkpoint: per-frame RHO volumes, the particle filter,
   GTSAM smoothing (``rho_track.pipeline.localize``).
3. Report: report.json, report.md, report.html, PNG plots (``rho_track.pipeline.report``).
Everything lands in one folder, with ``demo.json`` (settings, timings, outputs).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.io_utils import atomic_write_text
from rho_track.osm import DEFAULT_MAP
from rho_track.pipeline.localize import LocalizeConfig, Localizer
from rho_track.pipeline.report import report
from sequences import variations

Progress = Callable[[str, int, int], None]  # stage, done, total


@dataclass(frozen=True)
class DemoConfig:
    map: str = DEFAULT_MAP
    frames: int = 150
    seed: int = 0  # the training dataset's world seed
    sequence: int = 100  # sequence index: beyond the dataset's, a trajectory never rendered
    width: int = 512  # panorama size (the training dataset's)
    height: int = 256
    variation: str = "clean"

    def __post_init__(self) -> None:
        if self.frames < 2:
            raise ConfigError(f"--frames must be at least 2 (a sequence), got {self.frames}")
        if self.seed < 0 or self.sequence < 0:
            raise ConfigError(f"seed and sequence must be >= 0: {self.seed}, {self.sequence}")
        # the panorama sizes ``rho-track synth`` renders
        check(self, at_least={"width": 16, "height": 8}, one_of={"variation": variations.names()})


def fresh_dir(base: str | os.PathLike[str] = "rho-demo") -> Path:
    """``base`` if it does not exist (or is empty), else ``base-2``, ``base-3``, ..."""
    b = Path(base)
    cand, i = b, 1
    while cand.exists() and any(cand.iterdir()):
        i += 1
        cand = b.with_name(f"{b.name}-{i}")
    return cand


def render_sequence(
    path: Path, config: DemoConfig, progress: Progress | None = None
) -> tuple[Path, dict[str, Any]]:
    """Render the demo sequence into the log ``path``; returns it and what was rendered."""
    from sequences import LogWriter
    from sequences.synth import SynthConfig, SynthScene, frames, plan_sequence
    from sequences.synth.dataset import DatasetConfig, heldout_x_min
    from sequences.synth.sequence import sequence_meta

    scene = SynthScene.build(config.map, config.seed, SynthConfig(config.width, config.height))
    x_min = heldout_x_min(scene, DatasetConfig())
    held = scene.restricted(lambda pts: np.asarray(pts[:, 0] >= x_min))
    plan = plan_sequence(held, config.sequence, config.frames)
    name = f"demo-{config.map}-s{config.seed}-q{config.sequence}-{config.variation}"
    meta = sequence_meta(held, plan, config.variation, name)
    with LogWriter(path, meta) as w:
        for i, f in enumerate(frames(held, plan, config.variation)):
            w.write(f)
            if progress is not None:
                progress("render", i + 1, plan.n_frames)
    tr = plan.trajectory
    info = {
        "name": name,
        "travel_mode": tr.travel_mode,
        "speed_mps": round(float(tr.speed_mps), 2),
        "length_m": round(float(np.hypot(*np.diff(tr.poses[:, :2], axis=0).T).sum()), 1),
        "heldout_x_min_m": round(float(x_min), 1),
        "gps_outliers": int(plan.gps.outlier.sum()),
    }
    return path, info


def run_demo(
    out_dir: str | os.PathLike[str],
    config: DemoConfig = DemoConfig(),
    checkpoint: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run the demo into ``out_dir``; returns the summary written to ``demo.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log, info = render_sequence(out / "sequence.mcap", config, progress)
    t1 = time.perf_counter()
    loc = Localizer(config.map, LocalizeConfig(), checkpoint)
    n = config.frames

    done = 0

    def step(k: int) -> None:
        nonlocal done
        done += k
        if progress is not None:
            progress("localize", done, n)

    res = loc.run(log, out / "result.mcap", step)
    t2 = time.perf_counter()
    rep = report([res.path], out)
    t3 = time.perf_counter()
    summary = {
        "config": asdict(config),
        "checkpoint": str(loc.checkpoint),
        "sequence": info,
        "counts": res.counts,
        "timings_s": {
            "render": round(t1 - t0, 2),
            "localize": round(t2 - t1, 2),
            "localize_frames_per_s": res.timings["frames_per_s"],
            "report": round(t3 - t2, 2),
            "total": round(t3 - t0, 2),
        },
        "outputs": {
            "folder": str(out),
            "sequence_log": str(log),
            "result_log": str(res.path),
            "report_json": str(out / "report.json"),
            "report_md": str(out / "report.md"),
            "report_html": str(out / "report.html"),
            "plots": sorted(p.name for p in out.glob("*.png")),
        },
        "report": {k: rep[k] for k in ("frames", "per_frame", "filtered", "smoothed") if k in rep}
        | {"time_to_localize_frames": rep["time_to_localize_frames"]},
    }
    atomic_write_text(out / "demo.json", json.dumps(summary, indent=2) + "\n")
    return summary
