"""The pictures of docs/SYNTHETIC_DATA.md: sample renders, variations, a trajectory.

    .venv/bin/python scripts/synth_pictures.py [--out docs] [--seed 0]

Writes ``synth_clean.png`` (one 1024 x 512 panorama with its depth map), ``synth_variations.png``
(the same frame in all eight variations, 512 x 256 each) and ``synth_trajectory.png`` (a
sequence over the OSM raster: ground truth, GPS fixes, odometry aligned at the first frame).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.geo import compose
from rho_track.osm.render import colourize, with_credit, write_png
from sequences import variations
from sequences.synth.sequence import (
    SynthConfig,
    SynthScene,
    apply_variation,
    plan_sequence,
    render_frame,
)

U8 = NDArray[np.uint8]


def _label(img: U8, text: str) -> U8:
    out = np.ascontiguousarray(img.copy())
    cv2.rectangle(out, (0, 0), (8 + 11 * len(text), 24), (0, 0, 0), -1)
    cv2.putText(out, text, (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _depth_rgb(depth: NDArray[np.float32]) -> U8:
    d = np.nan_to_num(depth, posinf=200.0)
    x = (255 * np.clip(np.log1p(d) / np.log1p(200.0), 0, 1)).astype(np.uint8)
    c = cv2.applyColorMap(255 - x, cv2.COLORMAP_TURBO)[:, :, ::-1]
    c[~np.isfinite(depth)] = 0
    return np.asarray(c, np.uint8)


def make_pictures(out: Path, seed: int = 0, osm: str = "helsinki") -> list[Path]:
    scene = SynthScene.build(osm, seed, SynthConfig())
    plan = plan_sequence(scene, 0, 60)
    k = 20
    pano = render_frame(scene, plan, k)
    top = _label(pano.image, "clean 1024 x 512")
    bottom = _label(_depth_rgb(pano.depth), "depth (log scale, black = sky)")
    paths = [write_png(out / "synth_clean.png", np.concatenate([top, bottom]))]

    small = SynthScene(scene.map, scene.world, seed, SynthConfig(width=512, height=256))
    p2 = render_frame(small, plan, k)
    tiles = [
        _label(p2.image if v == "clean" else apply_variation(small, plan, k, v, p2), v)
        for v in variations.NAMES
    ]
    grid = np.concatenate([np.concatenate(tiles[i : i + 2], 1) for i in range(0, 8, 2)])
    paths.append(write_png(out / "synth_variations.png", grid))

    m = scene.map
    gt = plan.trajectory.poses
    gps = gt[:, :2] + plan.gps.errors
    od = plan.odom.poses
    # odometry drawn in the map frame, aligned to the ground truth at frame 0
    rel = np.array([od[0]] * len(od))
    from rho_track.geo import between

    aligned = compose(np.repeat(gt[:1], len(od), 0), between(rel, od))
    pts = np.concatenate([gt[:, :2], gps, aligned[:, :2]])
    lo, hi = pts.min(0) - 40.0, pts.max(0) + 40.0
    c = 0.5 * (lo + hi)
    half = float(max(hi - lo) / 2)
    tile = m.tile(float(c[0]), float(c[1]), half)
    rgb = np.ascontiguousarray(colourize(tile.raster, node_radius=1))
    scale = 2
    rgb = np.asarray(cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST))

    def px(xy: NDArray[np.float64]) -> NDArray[np.int32]:
        return np.round(tile.grid.world_to_pixel(xy) * scale).astype(np.int32)

    cv2.polylines(rgb, [px(aligned[:, :2])], False, (230, 140, 0), 2, cv2.LINE_AA)
    for q in px(gps):
        cv2.circle(rgb, (int(q[0]), int(q[1])), 4, (200, 0, 200), -1, cv2.LINE_AA)
    cv2.polylines(rgb, [px(gt[:, :2])], False, (0, 90, 220), 3, cv2.LINE_AA)
    q = px(gt[k, :2])
    cv2.circle(rgb, (int(q[0]), int(q[1])), 7, (0, 0, 0), 2, cv2.LINE_AA)
    for i, (text, col) in enumerate(
        (("ground truth", (0, 90, 220)), ("GPS fixes", (200, 0, 200)), ("odometry", (230, 140, 0)))
    ):
        cv2.putText(
            rgb, text, (10, 24 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.6, col, 2, cv2.LINE_AA
        )
    paths.append(write_png(out / "synth_trajectory.png", with_credit(rgb)))  # ODbL credit
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for p in make_pictures(Path(args.out), args.seed):
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
