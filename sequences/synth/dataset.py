"""Training datasets of synthetic panoramas from one OSM map.

Many sequences from one map, all variations of every frame, a reproducible 8:2
train/validation split by sequence, and a spatially disjoint held-out region (the
eastern ``heldout_fraction`` of the road network's x extent; train/val trajectories keep
``heldout_buffer_m`` away from it, so no map tile of the held-out region is seen in
training).

Layout of a dataset folder (every array a plain ``.npy``, so ``np.load(mmap_mode="r")``
reads one sample without loading the rest)::

    dataset.json         format, config, map, variations (order of axis 1 of images),
                         splits, held-out region, per-sequence records, counts
    map_canvas.npy       [3, Hm, Wm] uint8 OSM raster of the map (0.5 m/px, the
                         OSM classes of docs/ARCHITECTURE.md), grid in dataset.json["map"]["grid"]
    <split>/             train, val, heldout
      images.npy         [N, V, H, W, 3] uint8 equirectangular panoramas
      poses.npy          [N, 3] float64 ground truth (x_m, y_m, yaw_deg), map ENU
      gps.npy            [N, 2] float64 noisy GPS fix (x_m, y_m)
      odom.npy           [N, 3] float64 drifting odometry pose ("odom" frame)
      camera_height.npy  [N] float32 (m)
      sequence.npy       [N] int32 sequence id;  frame.npy [N] int32 index in it
      timestamp_ns.npy   [N] int64
      depth.npy          [N, H, W] float16 range (m, inf = sky), only with store_depth

Load with ``SynthDataset(path)`` (``sequences.synth.dataset_reader``); ``ds.tile(x, y,
32.0)`` cuts the 64 m x 64 m map tile around any point. The build writes into
``<out>.partial`` and renames it when done; an interrupted build resumes there (finished
sequences are skipped, same bytes).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.format import open_memmap

from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.io_utils import atomic_write_text
from rho_track.osm.map import OsmMap
from sequences import variations
from sequences.synth.dataset_reader import FORMAT, SPLITS
from sequences.synth.sequence import (
    SequencePlan,
    SynthConfig,
    SynthScene,
    apply_variation,
    plan_sequence,
    render_frame,
    rng_for,
)
from sequences.synth.trajectory import MAX_LATERAL_OFFSET_M

LATERAL_MARGIN_M = MAX_LATERAL_OFFSET_M + 1.0  # offsets from centre lines never cross borders


@dataclass(frozen=True)
class DatasetConfig:
    """What a dataset holds (change it with ``rho_track.config.override``)."""

    sequences: int = 24  # train + val
    heldout_sequences: int = 6
    frames_per_sequence: int = 30
    width: int = 512  # panorama resolution stored (render resolution)
    height: int = 256
    variations: tuple[str, ...] = variations.NAMES
    val_fraction: float = 0.2
    heldout_fraction: float = 0.2  # of the road network's x extent, on the east side
    heldout_buffer_m: float = 100.0
    store_depth: bool = False
    synth: SynthConfig = field(default_factory=SynthConfig)  # width, height: the above

    def __post_init__(self) -> None:
        check(
            self,
            non_negative=("heldout_buffer_m",),
            at_least={"sequences": 2, "heldout_sequences": 0, "frames_per_sequence": 1,
                      "width": 16, "height": 8},
        )  # fmt: skip
        if not self.variations:
            raise ConfigError("DatasetConfig.variations must name at least one variation, got ()")
        for v in self.variations:
            try:
                variations.get(v)
            except ConfigError as e:
                raise ConfigError(f"DatasetConfig.variations: {e}") from None
        # validation: max(1, round(fraction x sequences)) of them, at least one left to train on
        n = self.sequences
        if not (0.0 <= self.val_fraction < 1.0 and max(1, round(self.val_fraction * n)) < n):
            raise ConfigError(
                "DatasetConfig.val_fraction must be in [0, 1) and leave at least one of the "
                f"{n} sequences for training, got {self.val_fraction!r}"
            )
        # the eastern fraction of the roads, some left for training; none needed without
        # held-out sequences
        f = self.heldout_fraction
        if not (0.0 <= f < 1.0 and (f > 0.0 or self.heldout_sequences == 0)):
            raise ConfigError(
                "DatasetConfig.heldout_fraction must be in [0, 1), and > 0 with held-out "
                f"sequences, got {f!r}"
            )


def _config_hash(osm: str, seed: int, cfg: DatasetConfig) -> str:
    text = json.dumps([osm, seed, asdict(cfg)], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def heldout_x_min(scene: SynthScene, cfg: DatasetConfig) -> float:
    """East coordinate (m) where the held-out region starts: the easternmost
    ``heldout_fraction`` of the road graph's extent. Training and validation stay
    ``heldout_buffer_m`` west of it; the demo renders east of it."""
    xs = np.concatenate(
        [m.line[:, 0] for travel_mode in ("drive", "walk") for m in scene.graph(travel_mode).edges]
    )
    lo, hi = float(xs.min()), float(xs.max())
    return hi - cfg.heldout_fraction * (hi - lo)


def build_dataset(
    osm: str | os.PathLike[str],
    out: str | os.PathLike[str],
    seed: int = 0,
    config: DatasetConfig | None = None,
    progress: bool = False,
) -> Path:
    """Render a dataset into folder ``out`` (see the module docstring); returns ``out``.
    Resumable: an interrupted build continues from its ``.partial`` folder."""
    cfg = config or DatasetConfig()
    for v in cfg.variations:
        variations.get(v)
    if cfg.sequences < 2:
        raise ConfigError("a dataset needs at least 2 train/val sequences")
    out = Path(out)
    if out.exists():
        raise ConfigError(f"{out}: already exists (remove it or choose another folder)")
    synth = SynthConfig(
        cfg.width,
        cfg.height,
        cfg.synth.max_distance_m,
        cfg.synth.world,
        cfg.synth.trajectory,
        cfg.synth.gps,
        cfg.synth.odom,
    )
    build = PartialBuild(out, _config_hash(str(osm), seed, cfg))
    work, done = build.work, build.done

    scene = SynthScene.build(osm, seed, synth)
    layout = _plan(scene, cfg, seed)
    arrays = _open_arrays(work, cfg, layout.rows, resume=bool(done))
    bar = None
    if progress:
        from rho_track._progress import progress_bar

        todo = sum(p.n_frames for i, (_, p) in enumerate(layout.plans) if i not in done)
        bar = progress_bar(todo, f"dataset {out.name}")
    for i, (sc, p) in enumerate(layout.plans):
        if i in done:
            continue
        s, r0 = layout.row_of[i]
        _render_sequence(sc, p, i, cfg, arrays[s], r0, bar)
        build.mark_done(i)
    if bar is not None:
        bar.close()
    for s in SPLITS:
        for arr in arrays[s].values():
            if isinstance(arr, np.memmap):
                arr.flush()
    arrays.clear()

    np.save(work / "map_canvas.npy", scene.map.canvas)
    info = _dataset_info(osm, seed, cfg, scene, layout)
    atomic_write_text(work / "dataset.json", json.dumps(info, indent=1, default=str))
    return build.finish()


def map_record(m: OsmMap) -> dict[str, Any]:
    """dataset.json's ``map``: the file, its ENU origin and the canvas grid."""
    g = m.grid
    return {
        "file": m.path.name,
        "origin_lat": m.frame.origin_lat,
        "origin_lon": m.frame.origin_lon,
        "grid": {
            "x0": g.x0,
            "y0": g.y0,
            "resolution": g.resolution,
            "width": g.width,
            "height": g.height,
        },
    }


class PartialBuild:
    """A folder built in ``<out>.partial`` and renamed to ``out`` when done. The units
    (sequences, logs) finished before an interruption are in ``done`` when the build is
    started again with the same ``key`` (a hash of everything that shapes the result);
    another key starts afresh."""

    def __init__(self, out: Path, key: str) -> None:
        self.out = out
        self.key = key
        self.work = out.with_name(out.name + ".partial")
        self._state = self.work / "progress.json"
        self.done: set[int] = set()
        if self._state.exists():
            state = json.loads(self._state.read_text())
            if state.get("key") == key:
                self.done = set(state["done"])
            else:
                shutil.rmtree(self.work)
        self.work.mkdir(parents=True, exist_ok=True)

    def mark_done(self, unit: int) -> None:
        self.done.add(unit)
        atomic_write_text(self._state, json.dumps({"key": self.key, "done": sorted(self.done)}))

    def finish(self) -> Path:
        self._state.unlink()
        os.replace(self.work, self.out)
        return self.out


@dataclass(frozen=True)
class _Layout:
    """Which sequence goes where: its scene and plan, its split, its first row."""

    plans: list[tuple[SynthScene, SequencePlan]]
    split_of: dict[int, str]
    row_of: dict[int, tuple[str, int]]  # sequence -> (split, first row)
    rows: dict[str, int]  # frames per split
    x_split: float  # where the held-out region starts


def _plan(scene: SynthScene, cfg: DatasetConfig, seed: int) -> _Layout:
    """The seeded train/val split by sequence, the held-out region's sequences east of
    ``heldout_x_min``, every sequence's plan and rows."""
    x_split = heldout_x_min(scene, cfg)
    # centre lines keep LATERAL_MARGIN_M from the borders: offsets never cross them
    x_inner = x_split - cfg.heldout_buffer_m - LATERAL_MARGIN_M
    x_outer = x_split + LATERAL_MARGIN_M
    inner = scene.restricted(lambda pts: np.asarray(pts[:, 0] < x_inner))
    outer = scene.restricted(lambda pts: np.asarray(pts[:, 0] >= x_outer))
    n, nh, nf = cfg.sequences, cfg.heldout_sequences, cfg.frames_per_sequence
    perm = rng_for(seed, 4).permutation(n)
    n_val = max(1, round(cfg.val_fraction * n))
    split_of = {int(i): ("val" if k < n_val else "train") for k, i in enumerate(perm)}
    split_of.update({n + j: "heldout" for j in range(nh)})
    plans = []
    for i in range(n + nh):
        sc = outer if split_of[i] == "heldout" else inner
        plans.append((sc, plan_sequence(sc, i, nf)))
    rows: dict[str, int] = dict.fromkeys(SPLITS, 0)
    row_of: dict[int, tuple[str, int]] = {}
    for i, (_, p) in enumerate(plans):
        s = split_of[i]
        row_of[i] = (s, rows[s])
        rows[s] += p.n_frames
    return _Layout(plans, split_of, row_of, rows, x_split)


def _open_arrays(
    work: Path, cfg: DatasetConfig, rows: dict[str, int], resume: bool
) -> dict[str, dict[str, np.ndarray]]:
    """The memory-mapped ``.npy`` arrays of every split (reopened when resuming)."""
    nv, hh, ww = len(cfg.variations), cfg.height, cfg.width
    arrays: dict[str, dict[str, np.ndarray]] = {}
    for s in SPLITS:
        d = work / s
        d.mkdir(exist_ok=True)
        specs: dict[str, tuple[tuple[int, ...], Any]] = {
            "images": ((rows[s], nv, hh, ww, 3), np.uint8),
            "poses": ((rows[s], 3), np.float64),
            "gps": ((rows[s], 2), np.float64),
            "odom": ((rows[s], 3), np.float64),
            "camera_height": ((rows[s],), np.float32),
            "sequence": ((rows[s],), np.int32),
            "frame": ((rows[s],), np.int32),
            "timestamp_ns": ((rows[s],), np.int64),
        }
        if cfg.store_depth:
            specs["depth"] = ((rows[s], hh, ww), np.float16)
        arrays[s] = {}
        for name, (shape, dt) in specs.items():
            f = d / f"{name}.npy"
            mode = "r+" if f.exists() and resume else "w+"
            arrays[s][name] = open_memmap(f, mode=mode, dtype=dt, shape=shape)
    return arrays


def _render_sequence(
    sc: SynthScene,
    p: SequencePlan,
    i: int,
    cfg: DatasetConfig,
    a: dict[str, np.ndarray],
    r0: int,
    bar: Any,
) -> None:
    """Render sequence ``i`` (every frame in every variation) into rows ``r0 ...`` of its
    split's arrays, then flush them."""
    tr = p.trajectory
    for k in range(p.n_frames):
        pano = render_frame(sc, p, k)
        for j, v in enumerate(cfg.variations):
            a["images"][r0 + k, j] = (
                pano.image if v == "clean" else apply_variation(sc, p, k, v, pano)
            )
        if cfg.store_depth:
            a["depth"][r0 + k] = pano.depth.astype(np.float16)
        if bar is not None:
            bar.update(1)
    sl = slice(r0, r0 + p.n_frames)
    a["poses"][sl] = tr.poses
    a["gps"][sl] = tr.poses[:, :2] + p.gps.errors
    a["odom"][sl] = p.odom.poses
    a["camera_height"][sl] = tr.camera_height_m
    a["sequence"][sl] = i
    a["frame"][sl] = np.arange(p.n_frames)
    a["timestamp_ns"][sl] = tr.timestamps_ns
    for arr in a.values():
        if isinstance(arr, np.memmap):
            arr.flush()


def _dataset_info(
    osm: str | os.PathLike[str], seed: int, cfg: DatasetConfig, scene: SynthScene, lay: _Layout
) -> dict[str, Any]:
    """``dataset.json``: the config, image convention, map grid, held-out region, splits
    and every sequence's draws."""
    m = scene.map
    seqs = []
    for i, (_, p) in enumerate(lay.plans):
        s, r0 = lay.row_of[i]
        tr = p.trajectory
        seqs.append(
            {
                "id": i,
                "split": s,
                "rows": [r0, r0 + p.n_frames],
                "travel_mode": tr.travel_mode,
                "speed_mps": tr.speed_mps,
                "spacing_m": tr.spacing_m,
                "camera_height_m": tr.camera_height_m,
                "gps_bias_sigma_m": p.gps.bias_sigma_m,
                "gps_white_sigma_m": p.gps.white_sigma_m,
                "odom_scale_error": p.odom.scale_error,
                "odom_heading_sigma_deg": p.odom.heading_sigma_deg,
            }
        )
    n_seq = len(lay.plans)
    return {
        "format": FORMAT,
        "seed": seed,
        "osm": str(osm),
        "config": asdict(cfg),
        "variations": list(cfg.variations),
        "image": {
            "width": cfg.width,
            "height": cfg.height,
            "camera_model": "equirectangular",
            "convention": "rho_track.camera: column j centre at azimuth -180 + (j + 0.5) * "
            "360 / W deg relative to the heading (clockwise), row i centre at elevation "
            "90 - (i + 0.5) * 180 / H deg",
        },
        "map": map_record(m),
        "heldout_region": {
            "x_min": lay.x_split,
            "buffer_m": cfg.heldout_buffer_m,
            "train_val_x_max": lay.x_split - cfg.heldout_buffer_m,
        },
        "splits": {
            s: {
                "frames": lay.rows[s],
                "sequences": [i for i in range(n_seq) if lay.split_of[i] == s],
            }
            for s in SPLITS
        },
        "sequences": seqs,
        "world": {k: int(v) for k, v in sorted(scene.world.stats.items())},
    }
