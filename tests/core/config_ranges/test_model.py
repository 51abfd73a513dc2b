"""ModelConfig checks its ranges when it is made: every preset is valid and text
overrides are checked too. The generic range cases are in cases_model.py (run by
test_ranges.py)."""

from __future__ import annotations

import pytest

from rho_track.config import override
from rho_track.errors import ConfigError
from rho_track.model.configs import (
    PRESETS,
    ModelConfig,
    config_from_dict,
    config_to_dict,
    make_config,
)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_preset_is_valid_and_reloads(preset: str) -> None:
    cfg = make_config(preset)
    assert config_from_dict(config_to_dict(cfg)) == cfg


def test_set_overrides_are_checked_too() -> None:
    with pytest.raises(ConfigError, match=r"ModelConfig\.bev_resolution_m must be > 0"):
        override(ModelConfig(), ["bev_resolution_m=0"])
    assert make_config("tiny", ["latent_dim=16"]).latent_dim == 16
