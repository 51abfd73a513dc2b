"""The one config mechanism (rho_track.config.override) on the project's real configs."""

from __future__ import annotations

import dataclasses

import pytest

from filters.factor_graph import SmootherConfig
from filters.particle import ParticleFilterConfig
from rho_track.config import override, parse_items
from rho_track.errors import ConfigError
from rho_track.model.configs import ModelConfig
from rho_track.pipeline.localize import LocalizeConfig
from sequences.synth import DatasetConfig, TrajectoryConfig


def test_text_values_take_the_fields_types() -> None:
    c = override(
        LocalizeConfig(),
        ["tracking.filter.num_particles=2000", "likelihood_topic=yes", "filter=grid",
         "tracking.initial_xy=3,-4.5"],
    )  # fmt: skip
    n = c.tracking.filter.num_particles
    assert n == 2000 and isinstance(n, int)
    assert c.likelihood_topic is True and c.filter == "grid"
    assert c.tracking.initial_xy == (3.0, -4.5)
    assert override(c, ["tracking.initial_xy=none"]).tracking.initial_xy is None
    m = override(ModelConfig(), ["encoder_channels=8,16", "architecture=pinhole"])
    assert m.encoder_channels == (8, 16) and m.architecture == "pinhole"
    t = override(TrajectoryConfig(), ["travel_modes=walk", "travel_weights=1"])
    assert t.travel_modes == ("walk",) and t.travel_weights == (1.0,)


def test_text_and_values_agree_and_leave_the_original_alone() -> None:
    base = SmootherConfig()
    a = override(base, ["gps_inflation=3.5", "velocity.sigma_xy_m=0.2", "robust=cauchy"])
    b = override(
        base,
        gps_inflation=3.5,
        robust="cauchy",
        velocity=dataclasses.replace(base.velocity, sigma_xy_m=0.2),
    )
    assert a == b and a != base
    assert base.gps_inflation == 5.0 and base.velocity.sigma_xy_m != 0.2
    assert override(base) == base and override(base, {}) == base


def test_nested_keys_reach_every_level() -> None:
    d = override(DatasetConfig(), ["synth.trajectory.spacing_m=1,2", "frames_per_sequence=4"])
    assert d.synth.trajectory.spacing_m == (1.0, 2.0) and d.frames_per_sequence == 4
    assert d.synth.trajectory.travel_modes == TrajectoryConfig().travel_modes  # untouched


@pytest.mark.parametrize(
    ("conf", "items", "message"),
    [
        (ParticleFilterConfig(), ["num_particle=10"], r"unknown config key 'num_particle'"),
        (LocalizeConfig(), ["tracking.gate=1"], r"LocalizeConfig.tracking: unknown config key"),
        (LocalizeConfig(), ["num_rotations=many"], r"num_rotations: 'many' \(a number\)"),
        (LocalizeConfig(), ["likelihood_topic=maybe"], r"true or false"),
        (ModelConfig(), ["fusion=late"], r"'late' \(one of pof, none, prior_uv, prior_theta\)"),
        (ModelConfig(), ["encoder_channels=8,x"], r"encoder_channels"),
        (TrajectoryConfig(), ["spacing_m=1,2,3"], r"need 2 values"),
        (LocalizeConfig(), ["num_rotations.x=1"], r"has no keys of its own"),
        (LocalizeConfig(), ["filter"], r"not key=value"),
        (LocalizeConfig(), ["tracking.filter.num_particles=50"], r"num_particles must be >= 100"),
        (SmootherConfig(), ["optimizer=newton"], r"optimizer must be one of gnc, lm"),
        (SmootherConfig(), ["num_modes=2"], r"unknown config key 'num_modes'"),
    ],
)
def test_bad_overrides_are_config_errors(conf, items, message) -> None:
    with pytest.raises(ConfigError, match=message):
        override(conf, items)


def test_parse_items() -> None:
    assert parse_items(["a=1", " b.c = x=y "]) == {"a": "1", "b.c": "x=y"}
    with pytest.raises(ConfigError):
        parse_items(["=1"])
