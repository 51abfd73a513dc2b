"""The synthetic data's configs check their ranges when they are made: seeded
appearances and dotted overrides of nested configs. The generic range cases are in
cases_synth.py (run by test_ranges.py)."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.config import override
from rho_track.errors import ConfigError
from sequences.synth import DatasetConfig
from sequences.synth.render import sample_appearance


def test_seeded_appearances_are_valid() -> None:
    """``sample_appearance`` draws only appearances that pass the checks."""
    rng = np.random.default_rng(30)
    lit = [sample_appearance(rng).lit_windows for _ in range(500)]
    assert 0.0 <= min(lit) and max(lit) <= 0.15


def test_nested_configs_check_themselves_through_dotted_overrides() -> None:
    d = DatasetConfig()
    with pytest.raises(ConfigError, match=r"TrajectoryConfig\.spacing_m must be a range"):
        override(d, ["synth.trajectory.spacing_m=5,2"])
    with pytest.raises(ConfigError, match=r"WorldConfig\.missing_in_world must be in \[0, 1\]"):
        override(d, ["synth.world.missing_in_world=2"])
    with pytest.raises(ConfigError, match=r"GpsNoise\.outlier_prob"):
        override(d, ["synth.gps.outlier_prob=-0.5"])
    ok = override(d, ["synth.trajectory.travel_modes=walk", "synth.trajectory.travel_weights=1"])
    assert ok.synth.trajectory.travel_modes == ("walk",)
