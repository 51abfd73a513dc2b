"""A JSON-able description of a loaded map (``rho-track map-info``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from rho_track.osm.classes import CHANNEL_NAMES, CHANNELS
from rho_track.osm.map import OsmMap


def map_summary(m: OsmMap) -> dict[str, Any]:
    """Bounds, origin, feature and pixel counts per class of a map."""
    min_lon, min_lat, max_lon, max_lat = m.data.lonlat_bounds
    xmin, ymin, xmax, ymax = m.grid.extent
    pixels: dict[str, dict[str, int]] = {}
    for ch, (cname, names) in enumerate(zip(CHANNEL_NAMES, CHANNELS, strict=True)):
        counts = np.bincount(m.canvas[ch].ravel(), minlength=len(names) + 1)
        pixels[cname] = {
            names[i - 1]: int(counts[i]) for i in range(1, len(names) + 1) if counts[i]
        }
    return {
        "file": str(m.path),
        "origin": {"lat": m.frame.origin_lat, "lon": m.frame.origin_lon},
        "bounds_lonlat": {
            "min_lon": min_lon,
            "min_lat": min_lat,
            "max_lon": max_lon,
            "max_lat": max_lat,
        },
        "extent_enu_m": {"x_min": xmin, "y_min": ymin, "x_max": xmax, "y_max": ymax},
        "canvas_px": {"width": m.grid.width, "height": m.grid.height},
        "resolution_m": m.grid.resolution,
        "elements": dict(sorted(m.data.stats.items())),
        "features": m.data.class_counts(),
        "pixels": pixels,
    }


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable text of ``map_summary``."""
    b, e, c = s["bounds_lonlat"], s["extent_enu_m"], s["canvas_px"]
    lines = [
        f"map      {s['file']}",
        f"origin   lat {s['origin']['lat']:.7f}  lon {s['origin']['lon']:.7f}",
        f"bounds   lon {b['min_lon']:.6f}..{b['max_lon']:.6f}  "
        f"lat {b['min_lat']:.6f}..{b['max_lat']:.6f}",
        f"extent   x {e['x_min']:.1f}..{e['x_max']:.1f} m  y {e['y_min']:.1f}..{e['y_max']:.1f} m",
        f"canvas   {c['width']} x {c['height']} px at {s['resolution_m']} m/px",
        "elements " + ", ".join(f"{k}: {v}" for k, v in s["elements"].items()),
        "features per class:",
    ]
    lines += [f"  {k:<18} {v}" for k, v in s["features"].items()]
    return "\n".join(lines)
