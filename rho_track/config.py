"""The one config mechanism: frozen dataclasses with defaults, changed only through
:func:`override`.

Every config of the project (model, training, datasets, worlds, trajectories, sensor
noise, filters, smoother, the sequential layer, ``localize``) is a frozen dataclass whose
``__post_init__`` validates it, so a config that exists is a valid one. ``override``
returns a copy with some fields replaced, given as keyword values or as ``key=value``
strings (what the CLI's ``--set`` takes): text is converted to the field's type (bool,
int, float, str, None, tuples), a dotted key reaches into a nested config
(``tracking.gps_gate_chi2=20``), and an unknown key is a ConfigError that names the
valid ones.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Collection, Iterable, Mapping
from typing import Any, TypeVar

from rho_track.errors import ConfigError

T = TypeVar("T")


def check(
    conf: object,
    *,
    positive: Iterable[str] = (),
    non_negative: Iterable[str] = (),
    fraction: Iterable[str] = (),
    at_least: Mapping[str, float] | None = None,
    one_of: Mapping[str, Collection[object]] | None = None,
) -> None:
    """Range checks for a config's ``__post_init__``: the named fields must be finite and
    ``> 0`` (``positive``), ``>= 0`` (``non_negative``), in ``[0, 1]`` (``fraction``),
    ``>= bound`` (``at_least``) or one of the given values (``one_of``). The first field
    that is not raises ConfigError naming the config, the field and its value. A field
    that may be None is checked only when it is not."""
    where = type(conf).__name__
    rules: list[tuple[str, str, Any]] = [
        *((n, "> 0", lambda v: v > 0) for n in positive),
        *((n, ">= 0", lambda v: v >= 0) for n in non_negative),
        *((n, "in [0, 1]", lambda v: 0 <= v <= 1) for n in fraction),
        *((n, f">= {b:g}", lambda v, b=b: v >= b) for n, b in (at_least or {}).items()),
    ]
    for name, what, ok in rules:
        v = getattr(conf, name)
        if v is not None and not (math.isfinite(v) and ok(v)):
            raise ConfigError(f"{where}.{name} must be {what}, got {v!r}")
    for name, options in (one_of or {}).items():
        v = getattr(conf, name)
        if v not in options:
            opts = ", ".join(map(str, options))
            raise ConfigError(f"{where}.{name} must be one of {opts}, got {v!r}")


def parse_items(items: Iterable[str]) -> dict[str, str]:
    """``["a=1", "b.c=x"]`` -> ``{"a": "1", "b.c": "x"}``; an item without ``=`` raises."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not key=value")
        out[key.strip()] = value.strip()
    return out


def override(conf: T, items: Mapping[str, Any] | Iterable[str] | None = None, /, **kw: Any) -> T:
    """A copy of the frozen dataclass ``conf`` with fields replaced by ``items`` (a mapping,
    or ``key=value`` strings) and ``kw``. Text values are converted to the field's type;
    dotted keys go into nested dataclasses. Unknown keys and bad values raise ConfigError."""
    if items is None:
        changes: dict[str, Any] = {}
    elif isinstance(items, Mapping):
        changes = dict(items)
    else:
        changes = dict(parse_items(items))
    changes.update(kw)
    return _apply(conf, changes, type(conf).__name__)


def _apply(conf: T, changes: Mapping[str, Any], where: str) -> T:
    if not dataclasses.is_dataclass(conf) or isinstance(conf, type):
        raise ConfigError(f"{where}: not a config")
    fields = {f.name: f for f in dataclasses.fields(conf)}
    hints = typing.get_type_hints(type(conf))
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if head not in fields:
            raise ConfigError(
                f"{where}: unknown config key {key!r} (valid: {', '.join(sorted(fields))})"
            )
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    for head, sub in nested.items():
        current = direct.get(head, getattr(conf, head))
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"{where}: {head!r} has no keys of its own")
        direct[head] = _apply(current, sub, f"{where}.{head}")
    for key, value in direct.items():
        if isinstance(value, str) and hints[key] is not str:
            direct[key] = _from_text(hints[key], value, f"{where}.{key}")
    try:
        return dataclasses.replace(conf, **direct)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None


def _from_text(tp: Any, text: str, where: str) -> Any:
    """``text`` as a value of type ``tp`` (a field's annotation)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and text.lower() in ("none", "null", ""):
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _from_text(arg, text, where)
            except ConfigError:
                continue
        raise ConfigError(f"bad value for {where}: {text!r}")
    if origin is typing.Literal:
        if text not in [str(a) for a in args]:
            raise ConfigError(
                f"bad value for {where}: {text!r} (one of {', '.join(map(str, args))})"
            )
        return next(a for a in args if str(a) == text)
    if origin is tuple:
        parts = [p.strip() for p in text.split(",") if p.strip()]
        kinds = [args[0]] * len(parts) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(kinds) != len(parts):
            raise ConfigError(f"bad value for {where}: {text!r} (need {len(kinds)} values)")
        return tuple(_from_text(k, p, where) for k, p in zip(kinds, parts, strict=True))
    if tp is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"bad value for {where}: {text!r} (true or false)")
    if tp in (int, float):
        try:
            return tp(text)
        except ValueError:
            raise ConfigError(f"bad value for {where}: {text!r} (a number)") from None
    if tp is str or tp is Any:
        return text
    raise ConfigError(f"{where} cannot be set from text")
