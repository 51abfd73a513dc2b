"""Strict config overrides: ``with_overrides(conf, key=value)`` rejects unknown keys."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rho_track.errors import ConfigError

T = TypeVar("T")


def with_overrides(conf: T, **overrides: Any) -> T:
    """A copy of the frozen dataclass ``conf`` with some fields replaced; an unknown key
    raises ConfigError naming it and the valid keys."""
    names = {f.name for f in dataclasses.fields(conf)}  # type: ignore[arg-type]
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(
            f"{type(conf).__name__}: unknown key(s) {', '.join(unknown)} "
            f"(valid: {', '.join(sorted(names))})"
        )
    return dataclasses.replace(conf, **overrides)  # type: ignore[type-var]
