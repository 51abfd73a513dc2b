"""Reading a dataset folder (``sequences.synth.dataset`` documents the layout): its
``dataset.json``, the map canvas, and each split's arrays, memory-mapped so one sample
is read without loading the rest. Datasets of users' logs (``sequences.log_dataset``)
have the same format."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rho_track.errors import ConfigError
from rho_track.osm.map import cut_tile
from rho_track.osm.raster import RasterGrid

FORMAT = "rho-track-synth-dataset/1"
SPLITS = ("train", "val", "heldout")


@dataclass
class Split:
    """Memory-mapped arrays of one split (see the module docstring)."""

    images: NDArray[np.uint8]  # [N, V, H, W, 3]
    poses: NDArray[np.float64]
    gps: NDArray[np.float64]
    odom: NDArray[np.float64]
    camera_height: NDArray[np.float32]
    sequence: NDArray[np.int32]
    frame: NDArray[np.int32]
    timestamp_ns: NDArray[np.int64]
    depth: NDArray[np.float16] | None = None
    K: NDArray[np.float64] | None = None  # [N, 3, 3]: pinhole datasets (of logs)

    def __len__(self) -> int:
        return int(self.poses.shape[0])


class SynthDataset:
    """A dataset folder written by ``build_dataset``, memory-mapped."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        meta = self.root / "dataset.json"
        if not meta.exists():
            raise ConfigError(f"{self.root}: not a synthetic dataset (no dataset.json)")
        self.info: dict[str, Any] = json.loads(meta.read_text())
        if self.info.get("format") != FORMAT:
            raise ConfigError(f"{meta}: unknown format {self.info.get('format')!r}")
        self.variations: tuple[str, ...] = tuple(self.info["variations"])
        g = self.info["map"]["grid"]
        self.grid = RasterGrid(g["x0"], g["y0"], g["resolution"], g["width"], g["height"])
        self.canvas: NDArray[np.uint8] = np.load(
            self.root / "map_canvas.npy", mmap_mode="r", allow_pickle=False
        )
        self._splits: dict[str, Split] = {}
        # what the images are: panoramas, or (datasets of pinhole logs) pinhole frames
        self.camera_model: str = self.info["image"].get("camera_model", "equirectangular")

    def split(self, name: str) -> Split:
        if name not in SPLITS:
            raise ConfigError(f"unknown split {name!r}; one of {', '.join(SPLITS)}")
        if name not in self._splits:
            d = self.root / name
            arr = {
                f.stem: np.load(f, mmap_mode="r", allow_pickle=False)
                for f in sorted(d.glob("*.npy"))
            }
            self._splits[name] = Split(**arr)
        return self._splits[name]

    def image(self, split: str, i: int, variation: str = "clean") -> NDArray[np.uint8]:
        """Panorama ``[H, W, 3]`` of row ``i`` of ``split`` in ``variation``."""
        if variation not in self.variations:
            raise ConfigError(f"variation {variation!r} not in this dataset {self.variations}")
        return np.asarray(self.split(split).images[i, self.variations.index(variation)])

    def tile(
        self, x: float, y: float, half_size_m: float = 32.0
    ) -> tuple[NDArray[np.uint8], RasterGrid]:
        """The map tile ``[3, N, N]`` (N = 2 half_size / 0.5 m) centred on the canvas pixel
        nearest (x, y), zero outside the map, and its grid (as ``OsmMap.tile``)."""
        return cut_tile(self.canvas, self.grid, x, y, half_size_m)
