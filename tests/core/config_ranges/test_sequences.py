"""The sequence layer's configs check their ranges when they are made: the odometry
presets and ``--set`` overrides. The generic range cases are in cases_sequences.py (run by
test_ranges.py)."""

from __future__ import annotations

import pytest

from rho_track.config import override
from rho_track.errors import ConfigError
from sequences.noise import ODOM_PRESETS
from sequences.visual_odometry import VoConfig


def test_the_odometry_presets_are_valid() -> None:
    assert ODOM_PRESETS["none"].is_zero and not ODOM_PRESETS["high"].is_zero


def test_odometry_set_is_checked() -> None:
    """``rho-track odometry --set``: text overrides go through the same checks."""
    with pytest.raises(ConfigError, match=r"VoConfig\.ransac_px must be > 0, got 0.0"):
        override(VoConfig(), ["ransac_px=0"])
    assert override(VoConfig(), ["view_yaws_deg=0,90"]).view_yaws_deg == (0.0, 90.0)
