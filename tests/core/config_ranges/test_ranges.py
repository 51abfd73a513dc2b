"""Every config dataclass checks its ranges in ``__post_init__``: the defaults
construct, a value out of range is a ConfigError whose message names the field, and the
boundary values construct.

The cases live in plain data modules, one an area (cases_*.py), each with
``CONFIGS`` (the config classes), ``BAD`` and ``GOOD`` (each config's lists of changes; in
``BAD`` the first key of each is the field the error must name) and, where needed,
``REQUIRED`` (arguments a config cannot do without) and ``DEFAULTS`` (default values to
check)."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest

from rho_track.errors import ConfigError
from tests.core.config_ranges import (
    cases_demo,
    cases_filters,
    cases_learn,
    cases_model,
    cases_pipeline,
    cases_sequences,
    cases_synth,
)

AREAS: tuple[ModuleType, ...] = (
    cases_demo, cases_filters, cases_learn, cases_model, cases_pipeline, cases_sequences,
    cases_synth,
)  # fmt: skip

Changes = dict[str, Any]

CONFIGS: list[type] = [cls for area in AREAS for cls in area.CONFIGS]
BAD = [(c, ch) for area in AREAS for c, cases in area.BAD.items() for ch in cases]
GOOD = [(c, ch) for area in AREAS for c, cases in area.GOOD.items() for ch in cases]
REQUIRED: dict[type, Changes] = {k: v for a in AREAS for k, v in getattr(a, "REQUIRED", {}).items()}
DEFAULTS: dict[type, Changes] = {k: v for a in AREAS for k, v in getattr(a, "DEFAULTS", {}).items()}


def make(cls: type, changes: Changes) -> Any:
    """``cls`` with ``changes`` over the arguments it cannot do without."""
    return cls(**{**REQUIRED.get(cls, {}), **changes})


def has(cfg: Any, values: Changes) -> bool:
    return all(getattr(cfg, k) == v for k, v in values.items())


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_defaults_construct(cls: type) -> None:
    cfg = make(cls, {})
    assert cfg == make(cls, {})
    assert has(cfg, DEFAULTS.get(cls, {}))


@pytest.mark.parametrize(
    ("cls", "changes"), BAD, ids=[f"{c.__name__}.{next(iter(ch))}" for c, ch in BAD]
)
def test_out_of_range_values_are_config_errors_naming_the_field(
    cls: type, changes: Changes
) -> None:
    field = next(iter(changes))
    with pytest.raises(ConfigError, match=rf"\b{field}\b"):
        make(cls, changes)


@pytest.mark.parametrize(
    ("cls", "changes"), GOOD, ids=[f"{c.__name__}:{','.join(ch)}" for c, ch in GOOD]
)
def test_boundary_values_construct(cls: type, changes: Changes) -> None:
    assert has(make(cls, changes), changes)
