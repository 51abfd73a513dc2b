"""Benchmark: parse + rasterize of the bundled Helsinki extract, and tile queries/s.

    .venv/bin/python -m bench.bench_osm [--repeats 5]

Goal: >= 1,000 tiles of 128 x 128 px per second from a rasterized canvas.
"""

from __future__ import annotations

import argparse

import numpy as np

from bench._common import machine, median_time
from rho_track.osm import load_map


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tiles", type=int, default=5000)
    args = ap.parse_args()

    print(f"machine: {machine()}")
    t_load, all_load = median_time(lambda: load_map("helsinki"), args.repeats)
    m = load_map("helsinki")
    print(
        f"helsinki parse + rasterize ({m.grid.width} x {m.grid.height} px): "
        f"median {t_load:.3f} s over {args.repeats} runs "
        f"(min {min(all_load):.3f}, max {max(all_load):.3f})"
    )
    rng = np.random.default_rng(0)
    xmin, ymin, xmax, ymax = m.grid.extent
    centres = np.column_stack(
        [rng.uniform(xmin, xmax, args.tiles), rng.uniform(ymin, ymax, args.tiles)]
    )

    def query() -> None:
        for x, y in centres:
            m.tile(float(x), float(y), 32.0)

    t_tiles, _ = median_time(query, args.repeats)
    rate = args.tiles / t_tiles
    print(
        f"tile queries (128 x 128 px, half-size 32 m, random centres): "
        f"median {rate:,.0f} tiles/s over {args.repeats} runs of {args.tiles}"
    )


if __name__ == "__main__":
    main()
