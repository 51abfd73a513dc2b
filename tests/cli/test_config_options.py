"""The command line's options and ``--set`` come from the configs they fill: its defaults
are the configs' defaults, ``--set`` reaches every field of the tracking tree (the
particle and grid filters, the smoother, its inputs, relocalization, the tiles), and a
bad key is one line, exit code 2."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

import pytest

from rho_track.pipeline import batch
from rho_track.pipeline.localize import LocalizeConfig
from sequences.synth import DatasetConfig

BASE = ["localize", "a.mcap", "--osm", "m", "--out", "o"]


def _parsed(monkeypatch: pytest.MonkeyPatch, argv: list[str]) -> tuple[int, list[Any]]:
    """``rho-track`` on ``argv`` with the batch replaced: (exit code, configs it got)."""
    from rho_track.cli import main

    seen: list[LocalizeConfig] = []

    def fake(logs, osm, out, cfg, *args, **kwargs):
        seen.append(cfg)
        return batch.BatchOutcome([], [], [])

    monkeypatch.setattr(batch, "localize_batch", fake)
    monkeypatch.setattr(batch, "expand_logs", lambda items, manifests=(): items)
    return main(argv), seen


def test_cli_defaults_are_the_configs_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI reads its defaults from the configs it fills (none repeated): the options
    left out give exactly the default LocalizeConfig."""
    from rho_track.cli import build_parser
    from rho_track.learn.train import TrainConfig

    ns = build_parser("localize").parse_args(BASE)
    c = LocalizeConfig()
    got = (ns.particles, ns.rotations, ns.seed, ns.threads, ns.filter, ns.smooth)
    want = (c.tracking.filter.num_particles, c.num_rotations, c.seed, c.threads, c.filter,
            c.smooth)  # fmt: skip
    assert got == want
    code, seen = _parsed(monkeypatch, BASE)
    assert code == 0 and seen == [LocalizeConfig()]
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


_CHOICES = {"measurement": "mode", "robust": "huber", "optimizer": "gnc", "gps_model": "bias",
            "mixture_start": "top", "odometry_scale": "filter"}  # fmt: skip


def _other(name: str, value: Any) -> Any:
    """A valid value other than the default ``value`` of the field ``name``."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value / 2 if 0 < value <= 1 else (value * 2 if value else 0.5)
    return _CHOICES[name]


def _leaves(conf: Any, prefix: str) -> list[tuple[str, Any]]:
    """(dotted key, default value) of every non-config field below ``conf``."""
    out: list[tuple[str, Any]] = []
    for f in dataclasses.fields(conf):
        v = getattr(conf, f.name)
        if dataclasses.is_dataclass(v):
            out += _leaves(v, f"{prefix}{f.name}.")
        else:
            out.append((f"{prefix}{f.name}", v))
    return out


_T = LocalizeConfig().tracking
TRACKING = [
    (key, value)
    for sub in ("filter", "grid", "smoother", "modes", "relocalize", "tiles", "noise", "search")
    for key, value in _leaves(getattr(_T, sub), f"tracking.{sub}.")
    if value is not None
]


def test_every_filter_and_smoother_setting_is_in_the_tree() -> None:
    """The tree holds each filter's and the smoother's whole config (nothing left out)."""
    from filters import GridFilterConfig, ParticleFilterConfig, SmootherConfig

    keys = {k for k, _ in TRACKING}
    for sub, conf in (("filter", ParticleFilterConfig), ("grid.filter", GridFilterConfig),
                      ("smoother", SmootherConfig)):  # fmt: skip
        for f in dataclasses.fields(conf):
            hint = typing.get_type_hints(conf)[f.name]
            if not dataclasses.is_dataclass(hint):
                assert f"tracking.{sub}.{f.name}" in keys


@pytest.mark.parametrize(("key", "default"), TRACKING, ids=[k for k, _ in TRACKING])
def test_set_reaches_every_tracking_setting(
    monkeypatch: pytest.MonkeyPatch, key: str, default: Any
) -> None:
    new = _other(key.rsplit(".", 1)[1], default)
    code, seen = _parsed(monkeypatch, [*BASE, "--set", f"{key}={new}"])
    assert code == 0
    (cfg,) = seen
    node: Any = cfg
    for part in key.split("."):
        node = getattr(node, part)
    assert node == new and type(node) is type(default)
    assert cfg != LocalizeConfig()


def test_options_and_set_reach_nested_configs(monkeypatch, capsys) -> None:
    base = [*BASE, "--fixed-tile", "--particles", "900"]
    sets = [
        "--set",
        "tracking.gps_gate_chi2=20",
        "--set",
        "tracking.noise.odometry.sigma_scale=0.1",
    ]
    code, seen = _parsed(monkeypatch, [*base, *sets])
    assert code == 0
    (cfg,) = seen
    assert cfg.tracking.filter.num_particles == 900 and cfg.tracking.tiles.adaptive is False
    assert cfg.tracking.gps_gate_chi2 == 20.0 and cfg.tracking.noise.odometry.sigma_scale == 0.1
    assert _parsed(monkeypatch, [*base, "--set", "tracking.gate=1"])[0] == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown config key 'gate'" in err[0], err
    assert _parsed(monkeypatch, [*base, "--set", "tracking.filter.inject_max=2"])[0] == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inject_max must be in [0, 1]" in err[0], err


def test_search_area_and_gps_options(monkeypatch, capsys) -> None:
    """``--search-area whole`` searches first over the whole map, a box there; ``--gps
    off`` ignores the fixes; a box with X0 >= X1 or the wrong count is one line, exit 2."""
    code, (cfg,) = _parsed(monkeypatch, [*BASE, "--search-area", "whole"])
    s = cfg.tracking.search
    assert code == 0 and s.always and s.area is None and cfg.tracking.use_gps
    code, (cfg,) = _parsed(monkeypatch, [*BASE, "--search-area=-100,-50,200,80.5"])
    assert cfg.tracking.search.always and cfg.tracking.search.area == (-100.0, -50.0, 200.0, 80.5)
    code, (cfg,) = _parsed(monkeypatch, [*BASE, "--gps", "off", "--initial-xy", "3,4"])
    assert not cfg.tracking.use_gps and cfg.tracking.initial_xy == (3.0, 4.0)
    assert not cfg.tracking.search.always  # searched because there is no fix, near (3, 4)
    for bad in ("10,0,5,20", "1,2,3"):
        assert _parsed(monkeypatch, [*BASE, "--search-area", bad]) == (2, [])
        err = capsys.readouterr().err.strip().splitlines()
        assert "--search-area" in err[-1] and len(err[-1]) < 200
