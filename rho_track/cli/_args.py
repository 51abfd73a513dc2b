"""Argument types and helpers shared by the command modules."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
from collections.abc import Callable
from typing import Any

Handler = Callable[[argparse.Namespace], int]


def int_at_least(low: int, why: str = "") -> Callable[[str], int]:
    """An argparse type: an integer >= ``low`` (``why`` is added to the error)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {v}{why}")
        return v

    parse.__name__ = f"integer >= {low}"
    return parse


SEED = int_at_least(0)  # numpy seeds are non-negative (also any count that may be 0)
THREADS = int_at_least(1, " (torch's default of one thread per core was measured 13x slower "
                       "on 2 cores under load: bench/README.md)")  # fmt: skip
COUNT = int_at_least(1)


def floats(counts: tuple[int, ...], expect: str) -> Callable[[str], tuple[float, ...]]:
    """An argparse type: comma-separated numbers, as many as one of ``counts``."""

    def parse(text: str) -> tuple[float, ...]:
        try:
            v = tuple(float(x) for x in text.split(","))
        except ValueError:
            v = ()
        if len(v) not in counts:
            raise argparse.ArgumentTypeError(f"expected {expect}, got {text!r}")
        return v

    parse.__name__ = expect
    return parse


_XY = floats((2,), "'x,y' in metres")
_BOX = floats((4,), "'whole' or X0,Y0,X1,Y1 in metres")
FOV_RANGE = floats((2,), "LO,HI in degrees")
DISTORTION = floats((4, 5), "K1,K2,P1,P2[,K3]")
_HEIGHTS = floats((1, 2), "LO,HI (or one height) in metres")


def HEIGHT_RANGE(text: str) -> tuple[float, float]:
    """An argparse type: ``LO,HI`` camera heights above the ground (one value: both), with
    0 < LO <= HI."""
    v = _HEIGHTS(text)
    lo, hi = v[0], v[-1]
    if not 0 < lo <= hi:
        raise argparse.ArgumentTypeError(f"expected 0 < LO <= HI in metres, got {text!r}")
    return lo, hi


def parse_xy(text: str) -> tuple[float, float]:
    x, y = _XY(text)
    return x, y


def parse_area(text: str) -> tuple[float, float, float, float] | None:
    """``whole`` (None: the whole map) or an ENU box ``X0,Y0,X1,Y1`` (x0 < x1, y0 < y1)."""
    if text.strip().lower() == "whole":
        return None
    x0, y0, x1, y1 = _BOX(text)
    if not (x0 < x1 and y0 < y1):
        raise argparse.ArgumentTypeError(f"{text!r}: needs X0 < X1 and Y0 < Y1")
    return x0, y0, x1, y1


def parse_latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'LAT,LON' in degrees, got {text!r}") from None
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise argparse.ArgumentTypeError(f"{text!r} is not a latitude,longitude")
    return lat, lon


def add_log_input_args(sp: argparse.ArgumentParser, origin: bool = True) -> None:
    """``--topic ROLE=TOPIC`` (repeatable) and ``--origin LAT,LON``: how a log is read."""
    sp.add_argument(
        "--topic",
        type=parse_topic,
        action="append",
        default=[],
        metavar="ROLE=TOPIC",
        help="topic of a role (image, calibration, gps, odom, ground_truth); repeatable",
    )
    if origin:
        sp.add_argument(
            "--origin",
            type=parse_latlon,
            metavar="LAT,LON",
            help="ENU origin of a log without rho_track metadata (default: its first GPS "
            "fix, with a warning); also the origin of its ground truth's 'map' frame",
        )


def parse_topic(text: str) -> tuple[str, str]:
    role, sep, topic = text.partition("=")
    if not sep or not role or not topic:
        raise argparse.ArgumentTypeError(f"expected ROLE=TOPIC, got {text!r}")
    return role, topic


def default(owner: Any, name: str) -> Any:
    """The default of field ``name`` of a config dataclass (class or instance), or of
    parameter ``name`` of a function: CLI defaults are read, never repeated."""
    if dataclasses.is_dataclass(owner):
        if not isinstance(owner, type):
            return getattr(owner, name)
        f = next(f for f in dataclasses.fields(owner) if f.name == name)
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        raise KeyError(f"{owner.__name__}.{name} has no default")
    value = inspect.signature(owner).parameters[name].default
    if value is inspect.Parameter.empty:
        raise KeyError(f"{owner.__name__} has no default for {name}")
    return value
