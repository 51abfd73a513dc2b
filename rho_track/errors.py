"""One exception hierarchy for every error a user can cause (bad files, bad arguments).

The CLI prints ``str(error)`` on one line and exits with code 2; anything else is an
internal failure (exit code 1).
"""

from __future__ import annotations


class RhoTrackError(Exception):
    """Base class of all user-facing errors of rho-track."""


class ConfigError(RhoTrackError):
    """An invalid configuration key, value or preset name."""


class GeoError(RhoTrackError):
    """Coordinates that cannot be used (NaN, outside the valid local extent)."""


class MapError(RhoTrackError):
    """An OSM file that is missing, unreadable, truncated or empty."""


class TileError(RhoTrackError):
    """A tile request that cannot be served (centre outside the map, bad size)."""


class LogError(RhoTrackError):
    """An MCAP sequence log that is missing, unreadable or violates the log contract."""


class OutputError(RhoTrackError):
    """An output that cannot be written (a read-only folder, a full disk, a file where a
    folder must be)."""
