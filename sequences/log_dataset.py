"""Training datasets from sequence logs with ground truth (imports, ROS 2 bags, rendered
logs): the format ``sequences.synth.dataset`` writes and ``train``, ``evaluate`` and
``calibrate`` read unchanged.

- One OSM map for all logs: its raster (at the map's own origin) is the dataset's
  ``map_canvas.npy``; each log's poses and fixes are carried from the log's ENU frame to
  the map's through WGS84 (headings too, through a point 1 m ahead).
- Frames: every ``stride``-th frame that has ground truth (the rest are counted, not
  used); panoramas resized to ``width x height`` when they differ; pinhole frames (a
  dashcam's, a phone's: all logs of one dataset have one camera model) undistorted when
  they have distortion, resized to ``pinhole_width x pinhole_height``, with each frame's
  intrinsics of the stored image in ``K.npy`` (training samples are then those views,
  matched by the pinhole branch, ``rho_track.learn.data``); one variation,
  ``clean`` (a real image is what it is). Tiles are not stored: training cuts them around
  a GPS-like prior at load time, as for rendered data.
- Splits by log: ``val_fraction`` of the logs (at least one) for validation, the rest for
  training, drawn with ``seed``; ``heldout`` is empty (give held-out logs to a second
  dataset).
- Resumable and atomic as ``build_dataset``: written into ``<out>.partial`` (finished
  logs are skipped after an interruption, same bytes), renamed when done; a progress bar
  over frames.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.lib.format import open_memmap

from rho_track.camera import scale_intrinsics, undistort_pinhole
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.geo import LocalFrame
from rho_track.io_utils import atomic_write_text
from rho_track.osm.map import OsmMap, load_map
from sequences.frame import Frame
from sequences.log.reader import open_log
from sequences.synth.dataset import PartialBuild, map_record
from sequences.synth.dataset_reader import FORMAT, SPLITS

_ARRAYS = ("images", "poses", "gps", "odom", "camera_height", "sequence", "frame",
           "timestamp_ns")  # fmt: skip


@dataclass(frozen=True)
class LogDatasetConfig:
    stride: int = 1  # every stride-th frame with ground truth
    val_fraction: float = 0.2  # of the logs (at least one)
    width: int = 512  # panorama size in the dataset
    height: int = 256
    seed: int = 0  # the train/val draw
    pinhole_width: int = 256  # pinhole image size in the dataset (a 4:3 camera keeps its
    pinhole_height: int = 192  # shape; another aspect is stretched, K with it)

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ConfigError(f"stride must be at least 1, got {self.stride}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.width < 16 or self.height < 8 or self.width != 2 * self.height:
            raise ConfigError(
                f"panorama size {self.width} x {self.height}: need W = 2 H >= 16 (width, height)"
            )
        if self.pinhole_width < 16 or self.pinhole_height < 8:
            size = f"{self.pinhole_width} x {self.pinhole_height}"
            raise ConfigError(
                f"pinhole size {size} is too small (pinhole_width >= 16, pinhole_height >= 8)"
            )
        check(self, non_negative=("seed",))  # numpy's seeds


@dataclass(frozen=True)
class _LogPlan:
    path: str
    name: str
    split: str
    rows: tuple[int, int]  # [r0, r1) in its split
    frames_total: int
    frames_without_truth: int


def _to_map(enu: LocalFrame, osm: OsmMap, pose: np.ndarray) -> np.ndarray:
    """A Pose2 of the log's ENU frame -> the map's (through WGS84)."""
    x, y, yaw = (float(v) for v in pose)
    ahead = (x + np.sin(np.radians(yaw)), y + np.cos(np.radians(yaw)))
    pts = []
    for px, py in ((x, y), ahead):
        lat, lon, _ = enu.from_enu(px, py, 0.0)
        pts.append(np.ravel(osm.frame.to_enu_xy(float(lat), float(lon))))
    d = pts[1] - pts[0]
    return np.array([pts[0][0], pts[0][1], np.degrees(np.arctan2(d[0], d[1])) % 360.0])


def _used(frames_with_truth: int, stride: int) -> int:
    return (frames_with_truth + stride - 1) // stride


def _plan(logs: Sequence[str], cfg: LogDatasetConfig, read: dict[str, Any]) -> list[_LogPlan]:
    """Count the frames of every log (no image decoding), check it can be used, split."""
    counts = []
    models: set[str] = set()
    for p in logs:
        r = open_log(p, decode_images=False, **read)
        models.add(r.meta.camera_model)
        if len(models) > 1:
            other = sorted(models - {r.meta.camera_model})[0]
            raise ConfigError(
                f"{p}: a {r.meta.camera_model} log among {other} logs; one dataset holds one "
                "camera model"
            )
        n = with_gt = 0
        for f in r:
            n += 1
            with_gt += f.ground_truth is not None
        if with_gt == 0:
            why = f" ({r.ground_truth_refused})" if r.ground_truth_refused else ""
            raise ConfigError(f"{p}: no frame has ground truth{why}; nothing to train on")
        counts.append((p, r.meta.name or Path(p).name.removesuffix(".mcap"), n, with_gt))
    if len(counts) < 2:
        raise ConfigError("a dataset needs at least 2 logs (one for validation)")
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(counts))
    n_val = min(len(counts) - 1, max(1, round(cfg.val_fraction * len(counts))))
    val = set(order[:n_val].tolist())
    rows = dict.fromkeys(SPLITS, 0)
    plans = []
    for i, (p, name, n, with_gt) in enumerate(counts):
        s = "val" if i in val else "train"
        k = _used(with_gt, cfg.stride)
        plans.append(_LogPlan(str(p), name, s, (rows[s], rows[s] + k), n, n - with_gt))
        rows[s] += k
    return plans


def _open(
    work: Path, rows: Mapping[str, int], cfg: LogDatasetConfig, resume: bool, pinhole: bool
) -> dict:
    size = (cfg.pinhole_height, cfg.pinhole_width) if pinhole else (cfg.height, cfg.width)
    specs = {
        "images": ((1, *size, 3), np.uint8),
        "poses": ((3,), np.float64),
        "gps": ((2,), np.float64),
        "odom": ((3,), np.float64),
        "camera_height": ((), np.float32),
        "sequence": ((), np.int32),
        "frame": ((), np.int32),
        "timestamp_ns": ((), np.int64),
    }
    if pinhole:
        specs["K"] = ((3, 3), np.float64)
    arrays: dict[str, dict[str, np.ndarray]] = {}
    for s in SPLITS:
        d = work / s
        d.mkdir(exist_ok=True)
        arrays[s] = {}
        for name, (shape, dt) in specs.items():
            f = d / f"{name}.npy"
            mode = "r+" if f.exists() and resume else "w+"
            arrays[s][name] = open_memmap(f, mode=mode, dtype=dt, shape=(rows[s], *shape))
    return arrays


def _write_log(
    i: int, plan: _LogPlan, osm: OsmMap, cfg: LogDatasetConfig, a: dict, read: dict, bar: Any
) -> None:
    r = open_log(plan.path, **read)
    enu = LocalFrame(r.meta.origin_lat, r.meta.origin_lon)
    h = r.meta.camera_height_m
    row, k = plan.rows[0], 0
    for f in r:
        if f.ground_truth is None:
            continue
        if k % cfg.stride == 0:
            try:
                _write_row(a, row, f, enu, osm, cfg, i, h)
            except ConfigError as e:
                raise ConfigError(f"{plan.path}: {e}") from None
            row += 1
            if bar is not None:
                bar.update(1)
        k += 1
    if row != plan.rows[1]:
        raise ConfigError(f"{plan.path}: changed while the dataset was written")
    for arr in a.values():
        arr.flush()


def _write_row(
    a: dict, row: int, f: Frame, enu: LocalFrame, osm: OsmMap, cfg: LogDatasetConfig,
    seq: int, camera_height: float,
) -> None:  # fmt: skip
    assert f.image is not None and f.ground_truth is not None
    img: np.ndarray = f.image
    if "K" in a:  # a pinhole dataset
        img, a["K"][row] = _pinhole_image(f, cfg)
    elif img.shape[:2] != (cfg.height, cfg.width):
        img = cv2.resize(img, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)
    a["images"][row, 0] = img
    a["poses"][row] = _to_map(enu, osm, f.ground_truth)
    gps = np.full(2, np.nan)
    if f.gps is not None and np.all(np.isfinite(f.gps.xy)):
        gps = _to_map(enu, osm, np.array([*f.gps.xy, 0.0]))[:2]
    a["gps"][row] = gps
    a["odom"][row] = f.odom if f.odom is not None else np.full(3, np.nan)
    a["camera_height"][row] = camera_height
    a["sequence"][row] = seq
    a["frame"][row] = f.index
    a["timestamp_ns"][row] = f.timestamp_ns


def _pinhole_image(f: Frame, cfg: LogDatasetConfig) -> tuple[np.ndarray, np.ndarray]:
    """A pinhole frame undistorted (when it has distortion) and resized to the dataset's
    size, and the intrinsics of that image."""
    assert f.image is not None
    cam = f.camera
    if cam.K is None:
        raise ConfigError(f"frame {f.index}: a pinhole frame without intrinsics (no calibration)")
    img, K = f.image, np.asarray(cam.K, np.float64)
    h, w = img.shape[:2]
    if cam.D and any(abs(d) > 0 for d in cam.D):
        hfov = float(np.degrees(2 * np.arctan(w / (2 * K[0, 0]))))
        img, K = undistort_pinhole(img, K, cam.D, (w, h), hfov)
        h, w = img.shape[:2]
    sx, sy = cfg.pinhole_width / w, cfg.pinhole_height / h
    out = cv2.resize(img, (cfg.pinhole_width, cfg.pinhole_height), interpolation=cv2.INTER_AREA)
    return out, scale_intrinsics(K, sx, sy)


def build_log_dataset(
    logs: Sequence[str | os.PathLike[str]],
    osm: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: LogDatasetConfig | None = None,
    progress: bool = False,
    topics: Mapping[str, str] | None = None,
    origin: tuple[float, float] | None = None,
) -> Path:
    """Write the dataset of ``logs`` on ``osm`` into folder ``out`` (see the module
    docstring); returns ``out``. ``topics`` and ``origin`` say how to read the logs."""
    cfg = config or LogDatasetConfig()
    out = Path(out)
    if out.exists():
        raise ConfigError(f"{out}: already exists (remove it or choose another folder)")
    read: dict[str, Any] = {"topics": topics, "origin": origin}
    paths = [str(p) for p in logs]
    plans = _plan(paths, cfg, read)
    osm_map = load_map(osm)
    key = json.dumps([paths, str(osm_map.path), asdict(cfg), [asdict(p) for p in plans]])
    build = PartialBuild(out, hashlib.sha256(key.encode()).hexdigest())
    work, done = build.work, build.done
    rows = dict.fromkeys(SPLITS, 0)
    for p in plans:
        rows[p.split] = max(rows[p.split], p.rows[1])
    pinhole = open_log(paths[0], decode_images=False, **read).meta.camera_model == "pinhole"
    arrays = _open(work, rows, cfg, resume=bool(done), pinhole=pinhole)
    bar = None
    if progress:
        from rho_track._progress import progress_bar

        todo = sum(p.rows[1] - p.rows[0] for i, p in enumerate(plans) if i not in done)
        bar = progress_bar(todo, f"dataset {out.name}")
    try:
        for i, p in enumerate(plans):
            if i in done:
                continue
            _write_log(i, p, osm_map, cfg, arrays[p.split], read, bar)
            build.mark_done(i)
    finally:
        if bar is not None:
            bar.close()
    arrays.clear()
    np.save(work / "map_canvas.npy", osm_map.canvas)
    info = _info(osm_map, cfg, plans, rows, pinhole)
    atomic_write_text(work / "dataset.json", json.dumps(info, indent=1))
    return build.finish()


def _info(
    osm: OsmMap, cfg: LogDatasetConfig, plans: list[_LogPlan], rows: dict, pinhole: bool
) -> dict:
    image = (
        {"width": cfg.pinhole_width, "height": cfg.pinhole_height, "camera_model": "pinhole",
         "convention": "the logs' pinhole images, undistorted and resized; K.npy per frame"}
        if pinhole
        else {"width": cfg.width, "height": cfg.height, "camera_model": "equirectangular",
              "convention": "as the logs' panoramas (rho_track.camera), resized"}
    )  # fmt: skip
    return {
        "format": FORMAT,
        "source": "logs",
        "seed": cfg.seed,
        "osm": str(osm.path),
        "config": asdict(cfg),
        "variations": ["clean"],
        "image": image,
        "map": map_record(osm),
        "heldout_region": None,
        "splits": {
            s: {"frames": rows[s], "sequences": [i for i, p in enumerate(plans) if p.split == s]}
            for s in SPLITS
        },
        "sequences": [{"id": i, **asdict(p)} for i, p in enumerate(plans)],
    }
