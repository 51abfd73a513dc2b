"""The training dataset: splits by sequence, a disjoint held-out region, all variations,
memory-mapped loading, reproducible bytes, resumable builds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rho_track.config import override
from rho_track.errors import ConfigError
from sequences import variations as V
from sequences.synth import SynthConfig, TrajectoryConfig
from sequences.synth.dataset import DatasetConfig, build_dataset
from sequences.synth.dataset_reader import SynthDataset

CFG = DatasetConfig(
    sequences=5,
    heldout_sequences=2,
    frames_per_sequence=3,
    width=64,
    height=32,
    heldout_fraction=0.3,
    heldout_buffer_m=30.0,
    synth=SynthConfig(trajectory=TrajectoryConfig(min_component_m=50.0)),
)


@pytest.fixture(scope="module")
def built(town_osm: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_dataset(town_osm, tmp_path_factory.mktemp("ds") / "town", seed=2, config=CFG)


def test_layout_splits_and_region(built: Path) -> None:
    ds = SynthDataset(built)
    assert ds.variations == V.NAMES
    info = ds.info
    seqs = {s: set(info["splits"][s]["sequences"]) for s in ("train", "val", "heldout")}
    assert len(seqs["train"]) == 4 and len(seqs["val"]) == 1 and len(seqs["heldout"]) == 2
    assert not (seqs["train"] & seqs["val"]) and not (seqs["train"] & seqs["heldout"])
    region = info["heldout_region"]
    for name, want in seqs.items():
        sp = ds.split(name)
        assert len(sp) == 3 * len(want)
        assert set(np.unique(sp.sequence).tolist()) == want
        assert sp.images.shape == (len(sp), 8, 32, 64, 3) and sp.images.dtype == np.uint8
        assert isinstance(sp.images, np.memmap)
        x = sp.poses[:, 0]
        if name == "heldout":
            assert np.all(x >= region["x_min"])
        else:
            assert np.all(x < region["train_val_x_max"])
        np.testing.assert_array_equal(sp.frame, np.tile(np.arange(3), len(want)))
        err = np.hypot(*(sp.gps - sp.poses[:, :2]).T)
        assert np.median(err) < 40.0
    img = ds.image("train", 1, "fog")
    assert img.shape == (32, 64, 3)
    assert not np.array_equal(img, ds.image("train", 1, "clean"))


def test_tile_matches_the_map(built: Path, town_map) -> None:
    ds = SynthDataset(built)
    x, y = ds.split("train").poses[0, :2]
    raster, grid = ds.tile(x, y, 32.0)
    want = town_map.tile(x, y, 32.0)
    assert raster.shape == (3, 128, 128)
    np.testing.assert_array_equal(raster, want.raster)
    assert grid == want.grid


def test_same_seed_same_bytes_and_resume(built: Path, town_osm: Path, tmp_path: Path) -> None:
    again = build_dataset(town_osm, tmp_path / "again", seed=2, config=CFG)
    for s in ("train", "val", "heldout"):
        for f in ("images", "poses", "gps", "odom"):
            a = np.load(built / s / f"{f}.npy")
            b = np.load(again / s / f"{f}.npy")
            assert a.tobytes() == b.tobytes(), (s, f)
    # an interrupted build: the partial folder with some sequences done resumes to the same
    part = tmp_path / "resumed.partial"
    (tmp_path / "resumed").mkdir()
    (tmp_path / "resumed").rmdir()
    key_state = None
    import shutil

    shutil.copytree(again, part)
    meta = json.loads((part / "dataset.json").read_text())
    (part / "dataset.json").unlink()
    from sequences.synth.dataset import _config_hash

    key_state = {"key": _config_hash(str(town_osm), 2, CFG), "done": [0, 1]}
    (part / "progress.json").write_text(json.dumps(key_state))
    tr = np.load(part / "train" / "images.npy", mmap_mode="r+")
    rows = [r for r in meta["sequences"] if r["id"] in (2, 3, 4) and r["split"] == "train"]
    for r in rows:
        tr[r["rows"][0] : r["rows"][1]] = 0  # not rendered yet
    tr.flush()
    del tr
    resumed = build_dataset(town_osm, tmp_path / "resumed", seed=2, config=CFG)
    a = np.load(again / "train" / "images.npy")
    b = np.load(resumed / "train" / "images.npy")
    assert a.tobytes() == b.tobytes()
    assert not part.exists()


def test_errors(town_osm: Path, built: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="already exists"):
        build_dataset(town_osm, built, config=CFG)
    with pytest.raises(ConfigError, match="unknown variation"):
        build_dataset(town_osm, tmp_path / "x", config=override(CFG, variations=("hail",)))
    with pytest.raises(ConfigError, match=r"DatasetConfig: unknown config key .frames."):
        override(CFG, frames=3)
    with pytest.raises(ConfigError, match="not a synthetic dataset"):
        SynthDataset(tmp_path)
