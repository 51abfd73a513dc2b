"""DemoConfig's ranges: the cases that tests/core/config_ranges/test_ranges.py runs."""

from __future__ import annotations

from rho_track.pipeline.demo import DemoConfig

CONFIGS = (DemoConfig,)

DEFAULTS = {DemoConfig: {"frames": 150}}

# config: its changes; the first key of each is the field the ConfigError must name
BAD = {
    DemoConfig: [
        {"frames": 1},
        {"seed": -1},
        {"sequence": -1},
        {"width": 15},
        {"height": 7},
        {"variation": "hail"},
    ],
}

GOOD = {
    DemoConfig: [
        {"frames": 2, "seed": 0, "sequence": 0},
        {"width": 16, "height": 8, "variation": "night"},
    ],
}
