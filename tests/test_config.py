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
        ["num_particles=2000", "likelihood_topic=yes", "filter=grid", "tracking.initial_xy=3,-4.5"],
    )
    assert c.num_particles == 2000 and isinstance(c.num_particles, int)
    assert c.likelihood_topic is True and c.filter == "grid"
    assert c.tracking.initial_xy == (3.0, -4.5)
    assert override(c, ["tracking.initial_xy=none"]).tracking.initial_xy is None
    m = override(ModelConfig(), ["encoder_channels=8,16", "architecture=pinhole"])
    assert m.encoder_channels == (8, 16) and m.architecture == "pinhole"
    t = override(TrajectoryConfig(), ["travel_modes=walk", "travel_weights=1"])
    assert t.travel_modes == ("walk",) and t.travel_weights == (1.0,)


def test_text_and_values_agree_and_leave_the_original_alone() -> None:
    base = SmootherConfig()
    a = override(base, ["gps_inflation=3.5", "odometry.sigma_xy_m=0.2", "robust=cauchy"])
    b = override(
        base,
        gps_inflation=3.5,
        robust="cauchy",
        odometry=dataclasses.replace(base.odometry, sigma_xy_m=0.2),
    )
    assert a == b and a != base
    assert base.gps_inflation == 5.0 and base.odometry.sigma_xy_m != 0.2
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
        (LocalizeConfig(), ["num_particles=many"], r"num_particles: 'many' \(a number\)"),
        (LocalizeConfig(), ["likelihood_topic=maybe"], r"true or false"),
        (ModelConfig(), ["fusion=late"], r"'late' \(one of pof, none, prior_uv, prior_theta\)"),
        (ModelConfig(), ["encoder_channels=8,x"], r"encoder_channels"),
        (TrajectoryConfig(), ["spacing_m=1,2,3"], r"need 2 values"),
        (LocalizeConfig(), ["num_particles.x=1"], r"has no keys of its own"),
        (LocalizeConfig(), ["filter"], r"not key=value"),
        (LocalizeConfig(), ["num_particles=50"], r"num_particles must be at least 100"),
        (SmootherConfig(), ["optimizer=newton"], r"optimizer 'newton'"),
    ],
)
def test_bad_overrides_are_config_errors(conf, items, message) -> None:
    with pytest.raises(ConfigError, match=message):
        override(conf, items)


def test_parse_items() -> None:
    assert parse_items(["a=1", " b.c = x=y "]) == {"a": "1", "b.c": "x=y"}
    with pytest.raises(ConfigError):
        parse_items(["=1"])


def test_cli_defaults_are_the_configs_defaults() -> None:
    """The CLI reads its defaults from the configs it fills (none repeated)."""
    from rho_track.cli import build_parser
    from rho_track.learn.train import TrainConfig

    ns = build_parser("localize").parse_args(["localize", "a.mcap", "--osm", "m", "--out", "o"])
    c = LocalizeConfig()
    got = (ns.particles, ns.rotations, ns.seed, ns.threads, ns.filter, ns.smooth)
    assert got == (c.num_particles, c.num_rotations, c.seed, c.threads, c.filter, c.smooth)
    ns = build_parser("train").parse_args(["train", "--dataset", "d"])
    t = TrainConfig(dataset="d")
    got = (ns.lr, ns.max_epochs, ns.patience, ns.val_frames, ns.batch_size, ns.out, ns.seed)
    assert got == (t.lr, t.max_epochs, t.patience, t.val_frames, t.batch_size, t.out, t.seed)
    ns = build_parser("synth-dataset").parse_args(["synth-dataset", "--osm", "m", "--out", "o"])
    d = DatasetConfig()
    assert (ns.sequences, ns.heldout, ns.frames, ns.width, ns.height) == (
        d.sequences, d.heldout_sequences, d.frames_per_sequence, d.width, d.height,
    )  # fmt: skip
    full = build_parser()  # every command's arguments at once
    assert full.parse_args(["map-info", "helsinki"]).map == "helsinki"


def test_localize_set_reaches_nested_configs(monkeypatch, capsys) -> None:
    from rho_track.cli import main
    from rho_track.pipeline import localize

    seen: list[LocalizeConfig] = []

    def fake(logs, osm, out, cfg, *args, **kwargs):
        seen.append(cfg)
        return localize.BatchOutcome([], [], [])

    monkeypatch.setattr(localize, "localize_batch", fake)
    base = ["localize", "a.mcap", "--osm", "m", "--out", "o", "--fixed-tile", "--particles", "900"]
    sets = [
        "--set",
        "tracking.gps_gate_chi2=20",
        "--set",
        "tracking.noise.odometry.sigma_scale=0.1",
    ]
    assert main([*base, *sets]) == 0
    (cfg,) = seen
    assert cfg.num_particles == 900 and cfg.tracking.adaptive_tile is False
    assert cfg.tracking.gps_gate_chi2 == 20.0 and cfg.tracking.noise.odometry.sigma_scale == 0.1
    assert main([*base, "--set", "tracking.gate=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown config key 'gate'" in err[0], err
