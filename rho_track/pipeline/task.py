"""What every worker of a batch needs to localize a log: the map, the settings, the
checkpoint, and how to read the logs (``rho_track.pipeline.batch``, ``ray_engine``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from rho_track.pipeline.localize import LocalizeConfig


@dataclass(frozen=True)
class Task:
    osm: str  # a bundled map's name or an OSM file
    config: LocalizeConfig
    checkpoint: str | None  # None: the shipped checkpoint
    topics: Mapping[str, str] | None = None  # role -> topic (sequences.open_log)
    origin: tuple[float, float] | None = None  # ENU origin (lat, lon) for logs without one
