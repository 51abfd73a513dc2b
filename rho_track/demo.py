"""The main job on bundled defaults: ``rho-track demo``.

Today: parse the bundled Helsinki extract, rasterize it, write the map picture and a
summary. Later stages (synthetic sequence, RHO model, filters, report) extend it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from .io_utils import atomic_write_text
from .osm import DEFAULT_MAP, load_map
from .osm.render import colourize, with_legend, write_png
from .osm.summary import map_summary


def run_demo(out_dir: Path, map_name: str = DEFAULT_MAP) -> dict[str, Any]:
    """Run the demo into ``out_dir``; returns the summary that was written there."""
    t0 = time.perf_counter()
    m = load_map(map_name)
    t_load = time.perf_counter() - t0
    png = write_png(out_dir / "map.png", with_legend(colourize(m.canvas, node_radius=1), m.canvas))
    summary = map_summary(m)
    summary["timings_s"] = {"parse_and_rasterize": round(t_load, 3)}
    summary["outputs"] = {"map_png": str(png)}
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
