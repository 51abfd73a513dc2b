"""The lock (requirements/lock.txt) and pyproject.toml agree, and the environment the tests
run in is the lock's (when scripts/dev installed it)."""

from __future__ import annotations

import re
import sys
import sysconfig
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements" / "lock.txt"
EXTRAS = ("test", "ray", "dev")  # what scripts/dev locks, besides the dependencies


def parse_lock(text: str) -> tuple[dict[str, Version], dict[str, set[str]], dict[str, int]]:
    """Pinned versions, what each entry is there for (its ``# via`` lines) and its number of
    hashes, by canonical name."""
    pins: dict[str, Version] = {}
    via: dict[str, set[str]] = {}
    hashes: dict[str, int] = {}
    name = ""
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
        if m:
            name = canonicalize_name(m.group(1))
            pins[name] = Version(m.group(2))
            via[name], hashes[name] = set(), 0
            continue
        s = line.strip()
        if name and s.startswith("--hash=sha256:"):
            hashes[name] += 1
        elif name and s.startswith("#"):
            v = s.lstrip("#").strip()
            v = v[len("via") :].strip() if v.startswith("via") else v
            if v:
                via[name].add(v)
    return pins, via, hashes


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _requirements() -> list[Requirement]:
    p = _pyproject()["project"]
    reqs = [Requirement(r) for r in p["dependencies"]]
    for extra in EXTRAS:
        reqs += [Requirement(r) for r in p["optional-dependencies"][extra]]
    return reqs


def test_every_dependency_is_locked_at_a_version_its_range_admits() -> None:
    pins, _, hashes = parse_lock(LOCK.read_text())
    for r in _requirements():
        name = canonicalize_name(r.name)
        assert name in pins, f"{r.name} is in pyproject.toml but not in the lock"
        assert r.specifier.contains(pins[name], prereleases=True), (
            f"the lock's {r.name}=={pins[name]} is outside pyproject.toml's {r.specifier}"
        )
    assert all(n > 0 for n in hashes.values()), "a locked package without a hash"
    build = [Requirement(r) for r in _pyproject()["build-system"]["requires"]]
    for r in build:  # the editable install builds with the lock's backend, offline
        assert r.specifier.contains(pins[canonicalize_name(r.name)])


def test_the_locks_direct_entries_are_pyprojects() -> None:
    """An entry there only for pyproject.toml that pyproject.toml no longer names is stale."""
    _, via, _ = parse_lock(LOCK.read_text())
    direct = {n for n, v in via.items() if any(x.startswith("rho-track") for x in v)}
    assert direct == {canonicalize_name(r.name) for r in _requirements()}


def test_the_torch_of_the_lock_is_the_cpu_build() -> None:
    pins, _, hashes = parse_lock(LOCK.read_text())
    assert pins["torch"].local == "cpu" and hashes["torch"] == 1


def test_parse_lock_reads_pins_hashes_and_via() -> None:
    text = "\n".join([
        "a-b==1.2 \\", "    --hash=sha256:00 \\", "    --hash=sha256:11",
        "    # via rho-track (pyproject.toml)",
        "c==3.0+cpu \\", "    --hash=sha256:22", "    # via", "    #   -r requirements/lock.in",
        "    #   a-b",
    ])  # fmt: skip
    pins, via, hashes = parse_lock(text)
    assert pins == {"a-b": Version("1.2"), "c": Version("3.0+cpu")}
    assert hashes == {"a-b": 2, "c": 1}
    assert via == {"a-b": {"rho-track (pyproject.toml)"}, "c": {"-r requirements/lock.in", "a-b"}}


def _installed_lock() -> Path | None:
    """The lock scripts/dev installed this environment from (None: not its environment)."""
    stamp = Path(sys.prefix) / ".rho-track-installed"
    fields = stamp.read_text().split() if stamp.exists() else []
    return ROOT / fields[1] if len(fields) == 2 else None


def test_the_environment_is_exactly_the_lock() -> None:
    lock = _installed_lock()
    if lock is None:
        pytest.skip("not an environment of scripts/dev (its ranges are pyproject.toml's)")
    pins, _, _ = parse_lock(lock.read_text())
    # the environment's own site-packages (Ray puts its vendored psutil on sys.path)
    site = sorted({sysconfig.get_paths()[k] for k in ("purelib", "platlib")})
    installed = {canonicalize_name(d.metadata["Name"]): Version(d.version)
                 for d in metadata.distributions(path=site)}  # fmt: skip
    installed.pop("rho-track", None)
    wrong = {n: (str(pins.get(n)), str(v)) for n, v in installed.items() if pins.get(n) != v}
    missing = sorted(set(pins) - set(installed))
    assert not wrong and not missing, f"(lock, installed): {wrong}; not installed: {missing}"
