"""rho-track: camera localization on OpenStreetMap over whole image sequences.

The Python API, in a few lines (README, "Python API")::

    from rho_track import Localizer, read_result, report

    loc = Localizer("helsinki")  # an OSM file or a bundled map; the shipped model
    res = loc.run("drive.mcap", "drive.rho.mcap")  # MCAP or rosbag2 in, MCAP out
    track = read_result(res.path).tracks["smoothed"]  # [N x 3] (x_m, y_m, heading_deg)

Names (imported on first use, so ``import rho_track`` stays light):
``Localizer``, ``LocalizeConfig``, ``LocalizeResult``, ``localize`` (rho_track.pipeline.
localize), ``read_result``, ``ResultLog`` (rho_track.pipeline.results), ``report``
(rho_track.pipeline.report), ``export`` (rho_track.pipeline.export), ``load_map``,
``OsmMap`` (rho_track.osm), ``open_log``, ``Frame`` (sequences), ``RhoTrackError``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from rho_track._version import __version__
from rho_track.errors import RhoTrackError

_API = {
    "Localizer": "rho_track.pipeline.localize",
    "LocalizeConfig": "rho_track.pipeline.localize",
    "LocalizeResult": "rho_track.pipeline.localize",
    "localize": "rho_track.pipeline.localize",
    "read_result": "rho_track.pipeline.results",
    "ResultLog": "rho_track.pipeline.results",
    "report": "rho_track.pipeline.report",
    "export": "rho_track.pipeline.export",
    "load_map": "rho_track.osm",
    "OsmMap": "rho_track.osm",
    "open_log": "sequences",
    "Frame": "sequences",
}

if TYPE_CHECKING:  # the same names for type checkers
    from rho_track.osm import OsmMap, load_map
    from rho_track.pipeline.export import export
    from rho_track.pipeline.localize import LocalizeConfig, Localizer, LocalizeResult, localize
    from rho_track.pipeline.report import report
    from rho_track.pipeline.results import ResultLog, read_result
    from sequences import Frame, open_log


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'rho_track' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])


__all__ = [
    "Frame",
    "LocalizeConfig",
    "LocalizeResult",
    "Localizer",
    "OsmMap",
    "ResultLog",
    "RhoTrackError",
    "__version__",
    "export",
    "load_map",
    "localize",
    "open_log",
    "read_result",
    "report",
]
