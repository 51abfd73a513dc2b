"""State files that are parsed, never executed: Python objects <-> ``.npz`` bytes.

A state file (a resumable run's estimator, say) is an ``.npz`` archive: its arrays, and one
entry ``__tree__`` with a JSON tree that says how they and plain values make up the
object. Reading it runs no code from the file: ``numpy.load(allow_pickle=False)`` refuses
object arrays, and the tree can only name classes the reader passes in (``types``), which
are rebuilt from their saved attributes without calling ``__init__``. A foreign, corrupt
or planted file is a :class:`StateFileError`, never an import or a call.

What it holds: None, bool, int, float (NaN and infinities included), str, list, tuple,
dict (any encodable keys), set, frozenset, ``collections`` Counter / defaultdict (of a
builtin factory) / deque / OrderedDict, numpy arrays and scalars of numeric or bool
dtypes, ``numpy.random.Generator`` (its bit generator's state), and instances of the
allowed classes (their ``__getstate__``, rebuilt with ``__setstate__`` where the class
defines one, else attribute by attribute, frozen dataclasses included). An object reached
twice is stored once and comes back as one object, so aliasing (two filters sharing one
random stream) survives a round trip.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections import Counter, OrderedDict, defaultdict, deque
from collections.abc import Iterable
from typing import Any

import numpy as np

from rho_track.errors import RhoTrackError

TREE = "__tree__"
_BIT_GENERATORS = {
    c.__name__: c for c in (np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937,
                            np.random.Philox, np.random.SFC64)
}  # fmt: skip
_FACTORIES: dict[str, Any] = {"int": int, "float": float, "list": list, "dict": dict,
                              "set": set, "str": str}  # fmt: skip
_KINDS = frozenset("biufc")  # numeric and bool dtypes; object, void and strings are refused


class StateFileError(RhoTrackError):
    """A state file that is not one this reader wrote (foreign, corrupt or planted)."""


def _names(types: Iterable[type]) -> dict[str, type]:
    return {f"{t.__module__}.{t.__qualname__}": t for t in types}


class _Encoder:
    def __init__(self, types: Iterable[type]) -> None:
        self.allowed = set(types)
        self.arrays: list[np.ndarray] = []
        self.memo: dict[int, int] = {}  # id(obj) -> its node number
        self.keep: list[Any] = []  # what the memo's ids refer to, alive until the end

    def _shared(self, obj: Any) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """(the node for obj, None) the first time, ({"$ref": n}, node) after that."""
        n = self.memo.get(id(obj))
        if n is not None:
            return {"$ref": n}, None
        n = self.memo[id(obj)] = len(self.memo)
        self.keep.append(obj)
        node: dict[str, Any] = {"$id": n}
        return node, node

    def _array(self, a: np.ndarray) -> int:
        if a.dtype.kind not in _KINDS:
            raise TypeError(f"cannot store a numpy array of dtype {a.dtype}")
        self.arrays.append(a)
        return len(self.arrays) - 1

    def enc(self, obj: Any) -> Any:
        if obj is None or isinstance(obj, bool | str) or type(obj) is int:
            return obj
        if type(obj) is float:
            return obj if math.isfinite(obj) else {"$float": repr(obj)}
        if isinstance(obj, np.generic):
            return {"$scalar": self._array(np.asarray(obj))}
        if type(obj) is tuple:
            return {"$tuple": [self.enc(v) for v in obj]}
        if isinstance(obj, frozenset):
            return {"$frozenset": [self.enc(v) for v in obj]}
        ref, node = self._shared(obj)
        if node is None:
            return ref
        if type(obj) is list:
            node["$list"] = [self.enc(v) for v in obj]
        elif isinstance(obj, np.ndarray):
            node["$array"] = self._array(obj)
        elif type(obj) is set:
            node["$set"] = [self.enc(v) for v in obj]
        elif type(obj) is deque:
            node["$deque"] = [self.enc(v) for v in obj]
            node["maxlen"] = obj.maxlen
        elif type(obj) in (dict, Counter, OrderedDict, defaultdict):
            node["$dict"] = [[self.enc(k), self.enc(v)] for k, v in obj.items()]
            if type(obj) is not dict:
                node["kind"] = type(obj).__name__
            if isinstance(obj, defaultdict):
                f = obj.default_factory
                name = getattr(f, "__name__", None)
                if f is not None and _FACTORIES.get(str(name)) is not f:
                    raise TypeError(f"cannot store a defaultdict of {f!r}")
                node["factory"] = name if f is not None else None
        elif isinstance(obj, np.random.Generator):
            state = obj.bit_generator.state
            if state.get("bit_generator") not in _BIT_GENERATORS:
                raise TypeError(f"cannot store a {state.get('bit_generator')} generator")
            node["$generator"] = self.enc(state)
        elif type(obj) in self.allowed:
            node["$obj"] = f"{type(obj).__module__}.{type(obj).__qualname__}"
            node["state"] = self.enc(obj.__getstate__())
        else:
            raise TypeError(f"cannot store a {type(obj).__module__}.{type(obj).__qualname__}")
        return node


class _Decoder:
    def __init__(self, arrays: dict[str, np.ndarray], types: Iterable[type]) -> None:
        self.arrays = arrays
        self.types = _names(types)
        self.memo: dict[int, Any] = {}

    def _arr(self, i: Any) -> np.ndarray:
        a = self.arrays.get(f"a{i}") if type(i) is int else None
        if a is None:
            raise StateFileError(f"no array {i!r}")
        return a

    def _pairs(self, items: Any) -> list[tuple[Any, Any]]:
        if not isinstance(items, list) or not all(
            isinstance(p, list) and len(p) == 2 for p in items
        ):
            raise StateFileError("a malformed mapping")
        return [(self.dec(k), self.dec(v)) for k, v in items]

    def _seq(self, items: Any) -> list[Any]:
        if not isinstance(items, list):
            raise StateFileError("a malformed sequence")
        return [self.dec(v) for v in items]

    def dec(self, node: Any) -> Any:
        if node is None or isinstance(node, bool | int | float | str):
            return node
        if isinstance(node, list):  # only $list nodes hold lists
            raise StateFileError("a bare list in the tree")
        if not isinstance(node, dict):
            raise StateFileError(f"a {type(node).__name__} in the tree")
        if "$ref" in node:
            try:
                return self.memo[node["$ref"]]
            except (KeyError, TypeError):
                raise StateFileError("a reference to nothing") from None
        if "$float" in node:
            if node["$float"] not in ("nan", "inf", "-inf"):
                raise StateFileError("a malformed float")
            return float(node["$float"])
        if "$scalar" in node:
            a = self._arr(node["$scalar"])
            if a.ndim != 0:
                raise StateFileError("a scalar that is an array")
            return a[()]
        if "$tuple" in node:
            return tuple(self._seq(node["$tuple"]))
        if "$frozenset" in node:
            return frozenset(self._seq(node["$frozenset"]))
        n = node.get("$id")
        if type(n) is not int or n in self.memo:
            raise StateFileError("a node without a fresh id")
        return self._shared(n, node)

    def _shared(self, n: int, node: dict[str, Any]) -> Any:
        # containers and objects enter the memo before their contents, so that cycles close
        if "$list" in node:
            out: list[Any] = []
            self.memo[n] = out
            out.extend(self._seq(node["$list"]))
            return out
        if "$array" in node:
            self.memo[n] = a = self._arr(node["$array"])
            return a
        if "$set" in node:
            self.memo[n] = s = set(self._seq(node["$set"]))
            return s
        if "$deque" in node:
            maxlen = node.get("maxlen")
            if maxlen is not None and type(maxlen) is not int:
                raise StateFileError("a malformed deque")
            self.memo[n] = d = deque(self._seq(node["$deque"]), maxlen)
            return d
        if "$dict" in node:
            kind = node.get("kind", "dict")
            m: dict[Any, Any]
            if kind == "dict":
                m = {}
            elif kind == "Counter":
                m = Counter()
            elif kind == "OrderedDict":
                m = OrderedDict()
            elif kind == "defaultdict":
                f = node.get("factory")
                if f is not None and f not in _FACTORIES:
                    raise StateFileError(f"a defaultdict of {f!r}")
                m = defaultdict(_FACTORIES[f] if f is not None else None)
            else:
                raise StateFileError(f"a mapping of kind {kind!r}")
            self.memo[n] = m
            for k, v in self._pairs(node["$dict"]):  # (Counter.update would count the pairs)
                m[k] = v
            return m
        if "$generator" in node:
            state = self.dec(node["$generator"])
            kind = state.get("bit_generator") if isinstance(state, dict) else None
            bg = _BIT_GENERATORS.get(kind) if isinstance(kind, str) else None
            if bg is None:
                raise StateFileError("a generator of an unknown kind")
            b = bg()
            try:
                b.state = state
            except (TypeError, ValueError, KeyError) as e:
                raise StateFileError(f"a malformed generator state ({e})") from None
            self.memo[n] = g = np.random.Generator(b)
            return g
        if "$obj" in node:
            cls = self.types.get(node["$obj"]) if isinstance(node["$obj"], str) else None
            if cls is None:
                raise StateFileError(f"a class it may not build: {node['$obj']!r}")
            obj: Any = object.__new__(cls)
            self.memo[n] = obj
            state = self.dec(node.get("state"))
            if hasattr(cls, "__setstate__"):  # object has none: the class's own protocol
                obj.__setstate__(state)
            elif isinstance(state, dict) and all(isinstance(k, str) for k in state):
                for k, v in state.items():
                    object.__setattr__(obj, k, v)
            else:
                raise StateFileError(f"a malformed state for {node['$obj']}")
            return obj
        raise StateFileError(f"an unknown node {sorted(node)[:3]}")


def dumps(obj: Any, types: Iterable[type] = ()) -> bytes:
    """``obj`` as ``.npz`` bytes; ``types``: the classes whose instances it may hold
    (TypeError for anything else)."""
    e = _Encoder(types)
    tree = json.dumps(e.enc(obj), separators=(",", ":"), allow_nan=False).encode()
    buf = io.BytesIO()
    arrays: dict[str, Any] = {f"a{i}": a for i, a in enumerate(e.arrays)}
    arrays[TREE] = np.frombuffer(tree, np.uint8)
    np.savez(buf, **arrays)
    return buf.getvalue()


def loads(data: bytes, types: Iterable[type] = ()) -> Any:
    """The object of :func:`dumps`; only ``types`` may be built. StateFileError for a file
    that is not such a state (nothing in it is executed)."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise StateFileError(f"not a state file ({type(e).__name__}: {e})") from None
    raw = arrays.pop(TREE, None)
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise StateFileError("not a state file (no tree)")
    try:
        tree = json.loads(raw.tobytes())
    except ValueError:
        raise StateFileError("not a state file (its tree is not JSON)") from None
    try:
        return _Decoder(arrays, types).dec(tree)
    except RecursionError:
        raise StateFileError("a tree nested too deeply") from None
