"""State files (``rho_track.statefile``): round trips that keep types, aliasing and random
streams; anything outside the allow-list is refused on writing and on reading."""

from __future__ import annotations

import io
import json
import pickle
from collections import Counter, OrderedDict, defaultdict, deque
from dataclasses import dataclass, field

import numpy as np
import pytest

from rho_track.statefile import StateFileError, dumps, loads


@dataclass(frozen=True)
class _Frozen:
    a: float
    b: tuple[int, ...] = (1, 2)


@dataclass
class _Holder:
    rng: np.random.Generator
    other: np.random.Generator
    items: list[object] = field(default_factory=list)
    conf: _Frozen = field(default_factory=lambda: _Frozen(0.5))


class _Custom:
    """Drops an unstorable member on saving and rebuilds it on loading (the VO's CLAHE)."""

    def __init__(self) -> None:
        self.x = np.arange(3)
        self.handle = object()

    def __getstate__(self) -> dict[str, object]:
        s = dict(self.__dict__)
        s.pop("handle")
        return s

    def __setstate__(self, s: dict[str, object]) -> None:
        self.__dict__.update(s)
        self.handle = "rebuilt"


TYPES = (_Frozen, _Holder, _Custom)


def test_round_trip_keeps_values_types_and_aliasing() -> None:
    rng = np.random.default_rng(7)
    rng.normal(size=5)  # a stream part-way through
    shared = np.linspace(0, 1, 4)
    h = _Holder(rng, rng, [shared, shared, np.float32(1.5), np.int64(-3), float("nan")])
    h.items.append(h.items)  # a cycle
    obj = {
        "h": h,
        "counts": Counter(a=2, b=5),
        "timings": defaultdict(float, x=1.25),
        "window": deque([1.0, 2.0], maxlen=3),
        "ordered": OrderedDict([(3, "c"), ((1, 2), "t")]),
        "tuple": (1, "two", None, True, -float("inf")),
        "sets": ({1, 2}, frozenset({"a"})),
        "big": 2**100,
        "custom": _Custom(),
        "bools": np.array([True, False]),
    }
    back = loads(dumps(obj, TYPES), TYPES)
    hb = back["h"]
    assert isinstance(hb, _Holder) and hb.conf == _Frozen(0.5)
    assert hb.rng is hb.other  # one stream, as before
    assert hb.items[0] is hb.items[1] and hb.items[5] is hb.items  # aliasing and the cycle
    np.testing.assert_array_equal(hb.items[0], shared)
    assert type(hb.items[2]) is np.float32 and hb.items[2] == 1.5
    assert type(hb.items[3]) is np.int64 and hb.items[3] == -3
    assert np.isnan(hb.items[4])
    assert hb.rng.normal(size=3).tolist() == rng.normal(size=3).tolist()  # the same stream
    assert back["counts"] == Counter(a=2, b=5) and type(back["counts"]) is Counter
    assert type(back["timings"]) is defaultdict and back["timings"]["new"] == 0.0
    assert back["window"].maxlen == 3 and list(back["window"]) == [1.0, 2.0]
    assert back["ordered"] == OrderedDict([(3, "c"), ((1, 2), "t")])
    assert back["tuple"][:4] == (1, "two", None, True) and back["tuple"][4] == -float("inf")
    assert back["sets"] == ({1, 2}, frozenset({"a"})) and back["big"] == 2**100
    assert back["custom"].handle == "rebuilt" and back["custom"].x.tolist() == [0, 1, 2]
    assert back["bools"].dtype == bool


def test_writing_refuses_what_it_could_not_read_back() -> None:
    with pytest.raises(TypeError, match="_Frozen"):
        dumps(_Frozen(1.0))  # not in the allow-list
    with pytest.raises(TypeError, match="dtype object"):
        dumps(np.array([object()]))
    with pytest.raises(TypeError):
        dumps(defaultdict(lambda: 3))


class _Evil:
    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (eval, ("1/0",))


def _npz(tree: object, **arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    raw = np.frombuffer(json.dumps(tree).encode(), np.uint8)
    np.savez(buf, __tree__=raw, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


@pytest.mark.parametrize(
    "data",
    [
        pickle.dumps(_Evil()),  # a pickle is not a state file
        b"",
        dumps({"x": 1})[:-10],  # truncated
        _npz({"$id": 0, "$obj": "builtins.eval", "state": "1/0"}),  # a class not allowed
        _npz({"$id": 0, "$obj": f"{__name__}._Frozen", "state": {}}),  # allowed elsewhere only
        _npz({"$id": 0, "$generator": {"bit_generator": "Evil"}}),
        _npz({"$ref": 5}),
        _npz({"$id": 0, "$dict": [[1, 2]], "kind": "defaultdict", "factory": "eval"}),
        _npz({"$scalar": 0}, a0=np.zeros(2)),
        _npz([1, 2]),  # a bare list
    ],
)
def test_reading_refuses_foreign_files(data: bytes) -> None:
    with pytest.raises(StateFileError):
        loads(data)


def test_object_arrays_are_refused_not_unpickled(tmp_path) -> None:
    buf = io.BytesIO()
    np.savez(buf, __tree__=np.frombuffer(b'{"$id":0,"$array":0}', np.uint8),
             a0=np.array([_Evil()], dtype=object))  # fmt: skip
    with pytest.raises(StateFileError):
        loads(buf.getvalue())
