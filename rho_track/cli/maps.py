"""``map-info`` and ``rasterize``: what an OSM extract holds, and how it is drawn."""

from __future__ import annotations

import argparse
import json

from rho_track.cli._args import parse_xy


def _map_info(args: argparse.Namespace) -> int:
    from rho_track.osm import load_map
    from rho_track.osm.summary import format_summary, map_summary

    s = map_summary(load_map(args.map))
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0


def _rasterize(args: argparse.Namespace) -> int:
    from rho_track.osm import load_map
    from rho_track.osm.render import colourize, with_credit, with_legend, write_png

    m = load_map(args.map)
    if args.center is None:
        raster = m.canvas
        what = f"whole map, {m.grid.width} x {m.grid.height} px"
    else:
        t = m.tile(args.center[0], args.center[1], args.half_size)
        raster = t.raster
        what = f"tile at ({args.center[0]:.1f}, {args.center[1]:.1f}) m, {t.size} x {t.size} px"
    rgb = colourize(raster, node_radius=args.node_radius)
    out = write_png(args.out, with_credit(rgb) if args.no_legend else with_legend(rgb, raster))
    print(f"wrote {out} ({what}, {m.grid.resolution} m/px)")
    return 0


def register(name: str, sp: argparse.ArgumentParser) -> None:
    if name == "map-info":
        sp.set_defaults(handler=_map_info)
        sp.add_argument("map", help="OSM file (.osm, .osm.pbf, .osm.bz2) or a bundled map name")
        sp.add_argument("--json", action="store_true", help="print JSON")
    elif name == "rasterize":
        sp.set_defaults(handler=_rasterize)
        sp.add_argument("map", help="OSM file or a bundled map name")
        sp.add_argument("--out", required=True, help="output .png")
        sp.add_argument("--center", type=parse_xy, help="tile centre 'x,y' in the map's ENU metres")
        sp.add_argument("--half-size", type=float, default=32.0, help="tile half-size in m (32)")
        sp.add_argument("--node-radius", type=int, default=0, help="draw nodes as discs (px)")
        sp.add_argument("--no-legend", action="store_true", help="omit the legend panel")
