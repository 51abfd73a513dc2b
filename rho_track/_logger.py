"""The package logger (one for rho_track, filters and sequences)."""

from __future__ import annotations

import logging

logger = logging.getLogger("rho_track")
