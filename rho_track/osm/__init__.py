"""OpenStreetMap: parse extracts, classify tags, rasterize, serve tiles."""

from rho_track.osm.classes import AREAS, CHANNELS, NODES, WAYS
from rho_track.osm.map import DEFAULT_MAP, OsmMap, Tile, bundled_maps, load_map, resolve_map
from rho_track.osm.parse import OsmData, parse_osm
from rho_track.osm.raster import DEFAULT_RESOLUTION_M, RasterGrid

__all__ = [
    "AREAS",
    "CHANNELS",
    "DEFAULT_MAP",
    "DEFAULT_RESOLUTION_M",
    "NODES",
    "WAYS",
    "OsmData",
    "OsmMap",
    "RasterGrid",
    "Tile",
    "bundled_maps",
    "load_map",
    "parse_osm",
    "resolve_map",
]
