"""Batches of logs for ``localize`` and ``report``: which logs a command line names, which
results are already done, and localizing them in worker processes or on Ray.

A ``LOG`` argument is an MCAP file, a rosbag2 folder (``metadata.yaml`` beside its
``.mcap`` files), a folder of those (searched recursively; a rosbag2 folder inside is one
log, its own ``.mcap`` files are not logs of their own), or a glob pattern (``*``, ``?``,
``[``; ``**`` recursive) of them; ``--manifest FILE`` adds one path or pattern per line
(relative to the manifest's folder; blank lines and ``#`` comments skipped). The logs are
deduplicated and sorted; a name that matches nothing is an error (a typo should not pass
as an empty batch).

A result is *done* (``--skip-done``) when it is a complete MCAP (its summary section
reads: a file cut short has none), holds exactly one ``/rho/log`` summary record (written
last, after the smoother), and that record counts as many frames as the input log has.

``localize_batch`` checks the checkpoint, the map, the output folders and every log
before any work, then localizes the logs one after the other, in ``workers`` spawned
processes (one model each), or on Ray actors (``rho_track.pipeline.ray_engine``), with
one progress bar over all frames. A log that cannot be opened or fails later is recorded
in the outcome and the batch goes on.
"""

from __future__ import annotations

import glob
import multiprocessing as mp
import os
import queue
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from rho_track._progress import progress_bar
from rho_track.errors import ConfigError, RhoTrackError
from rho_track.io_utils import writable_folder
from rho_track.pipeline.keys import LOG_TOPIC
from rho_track.pipeline.localize import LocalizeConfig, Localizer, LocalizeResult, Progress
from rho_track.pipeline.ray_engine import localize_on_ray
from rho_track.pipeline.results import Decoders, summary_record
from rho_track.pipeline.task import Task
from sequences import open_log
from sequences.log.bag import BAG_METADATA
from sequences.log.reader import DATA_ERRORS

_GLOB = set("*?[")
_READ_ERRORS: tuple[type[BaseException], ...] = (*DATA_ERRORS, ValueError, KeyError, TypeError)


def _logs_in(folder: Path) -> list[Path]:
    """The logs inside ``folder``: rosbag2 folders (as one log each) and other .mcap files."""
    if (folder / BAG_METADATA).is_file():
        return [folder]
    bags = sorted(p.parent for p in folder.rglob(BAG_METADATA))
    files = [p for p in sorted(folder.rglob("*.mcap"))
             if not any(b == p.parent or b in p.parents for b in bags)]  # fmt: skip
    return sorted([*bags, *files])


def _expand(item: str, base: Path | None = None) -> list[Path]:
    p = Path(item) if base is None or os.path.isabs(item) else base / item
    if _GLOB & set(item):
        hits = [Path(h) for h in sorted(glob.glob(str(p), recursive=True))]
        out: list[Path] = []
        for h in hits:
            out += _logs_in(h) if h.is_dir() else [h]
        if not out:
            raise ConfigError(f"{item}: the pattern matches no log")
        return out
    if p.name == BAG_METADATA:
        return [p.parent]
    if p.is_dir():
        found = _logs_in(p)
        if not found:
            raise ConfigError(f"{p}: a folder without .mcap files or rosbag2 folders")
        return found
    return [p]  # a file (or a missing path: open_log names the problem)


def read_manifest(path: str | os.PathLike[str]) -> list[str]:
    m = Path(path)
    try:
        text = m.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{m}: unreadable manifest ({type(e).__name__}: {e})") from None
    return [
        ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")
    ]


def expand_logs(
    items: Iterable[str], manifests: Sequence[str | os.PathLike[str]] = ()
) -> list[Path]:
    """The logs named by ``items`` and the ``manifests`` (module docstring), deduplicated
    by resolved path, in sorted order."""
    found: list[Path] = []
    for it in items:
        found += _expand(str(it))
    for m in manifests:
        base = Path(m).parent
        for it in read_manifest(m):
            found += _expand(it, base)
    seen: dict[Path, Path] = {}
    for p in found:
        seen.setdefault(p.resolve(), p)
    if not seen:
        raise ConfigError("no logs given")
    return sorted(seen.values(), key=lambda p: str(p))


def result_frames(result: str | os.PathLike[str]) -> int | None:
    """The frames a result's ``/rho/log`` summary counts, or None when the result is
    missing, cut short (no summary section), unreadable or has no single summary."""
    p = Path(result)
    if not p.is_file():
        return None
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            ids = [c.id for c in summary.channels.values() if c.topic == LOG_TOPIC]
            counts = summary.statistics.channel_message_counts
            if len(ids) != 1 or counts.get(ids[0]) != 1:
                return None
            decode = Decoders("ros2" if summary.channels[ids[0]].message_encoding == "cdr"
                               else "foxglove")  # fmt: skip
            for schema, ch, msg in reader.iter_messages(topics=[LOG_TOPIC]):
                record = summary_record(decode(schema, ch, msg.data))
                return int(record.get("counts", {}).get("frames", -1))
    except _READ_ERRORS:
        return None
    return None


def is_done(result: str | os.PathLike[str], input_frames: int) -> bool:
    """Whether ``result`` is a complete result of a log of ``input_frames`` frames."""
    return result_frames(result) == input_frames


def output_paths(logs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str]) -> list[Path]:
    """OUT.mcap for one log; otherwise OUT is a folder (an existing one, or a name without
    a suffix) receiving ``<stem>.rho.mcap`` each."""
    o = Path(out)
    ins = [Path(p).parent if Path(p).name == BAG_METADATA else Path(p) for p in logs]
    if o.suffix != ".mcap" and o.suffix and not o.is_dir():
        raise ConfigError(
            f"--out {o}: a result is a .mcap file (one log) or a folder (an existing one, or "
            "a name without a suffix)"
        )
    if o.suffix == ".mcap":
        if len(ins) != 1:
            raise ConfigError(f"{o}: several logs need an output folder, not a .mcap file")
        paths = [o]
    else:
        names = [f"{p.name.removesuffix('.mcap')}.rho.mcap" for p in ins]
        if len(set(names)) == len(names):
            paths = [o / n for n in names]
        else:  # same names in different folders: keep the folders below their common one
            absolute = [p.resolve() for p in ins]
            root = Path(os.path.commonpath([str(a.parent) for a in absolute]))
            paths = [
                o / a.parent.relative_to(root) / n for a, n in zip(absolute, names, strict=True)
            ]
    if len(set(paths)) != len(paths):
        raise ConfigError("two input logs are the same log; their outputs would collide")
    for i, p in zip(ins, paths, strict=True):
        if p.resolve() == i.resolve():
            raise ConfigError(f"{p}: the output would overwrite the input log")
    return paths


@dataclass(frozen=True)
class BatchOutcome:
    """What a batch did: results written, logs skipped as done, logs that failed."""

    results: list[LocalizeResult]
    skipped: list[tuple[Path, Path]]  # (log, its complete result)
    failed: list[tuple[Path, RhoTrackError]]

    @property
    def outputs(self) -> list[Path]:
        """Every complete result of the batch, written now or before (for its report)."""
        return sorted([r.path for r in self.results] + [o for _, o in self.skipped])


ENGINES = ("local", "ray")


def localize_batch(
    logs: Sequence[str | os.PathLike[str]],
    osm: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: LocalizeConfig = LocalizeConfig(),
    checkpoint: str | os.PathLike[str] | None = None,
    workers: int = 1,
    progress: bool = True,
    topics: Mapping[str, str] | None = None,
    origin: tuple[float, float] | None = None,
    skip_done: bool = False,
    engine: str = "local",
    ray_address: str | None = None,
) -> BatchOutcome:
    """Localize a batch of logs (``output_paths`` names the outputs; module docstring):
    ``workers`` local processes, or one Ray actor per worker (``engine="ray"``).
    ``skip_done``: logs whose result is complete (``is_done``) are not localized again."""
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    if engine not in ENGINES:
        raise ConfigError(f"--engine {engine!r} not in {', '.join(ENGINES)}")
    paths = [Path(p) for p in logs]
    outs = output_paths(paths, out)
    for folder in sorted({o.parent for o in outs}):
        writable_folder(folder)  # before any work: a read-only folder fails here, in one line
    task = Task(str(osm), config, None if checkpoint is None else str(checkpoint), topics, origin)
    loc = Localizer(osm, config, task.checkpoint)  # checks the checkpoint and the map first
    failed: list[tuple[Path, RhoTrackError]] = []
    skipped: list[tuple[Path, Path]] = []
    jobs: list[tuple[Path, Path, int]] = []  # (log, result, frames)
    for p, o in zip(paths, outs, strict=True):
        try:
            r = open_log(p, decode_images=False, topics=topics, origin=origin)
            loc.map_for(r.meta)
        except RhoTrackError as e:
            failed.append((p, e))
            continue
        if skip_done and is_done(o, len(r)):
            skipped.append((p, o))
        else:
            jobs.append((p, o, len(r)))
    total = sum(n for _, _, n in jobs)
    with progress_bar(total, "localize", disable=not progress or not jobs) as bar:
        if engine == "ray":
            done = localize_on_ray(
                [(p, o) for p, o, _ in jobs], task, workers, ray_address,
                lambda i: bar.update(jobs[i][2]),
            )  # fmt: skip
        elif workers == 1 or len(jobs) <= 1:
            done = []
            for p, o, _ in jobs:
                try:
                    done.append(loc.run(p, o, bar.update, topics, origin))
                except RhoTrackError as e:
                    done.append(e)
        else:
            done = _in_processes(jobs, task, workers, bar.update)
    results: list[LocalizeResult] = []
    for (p, _, _), d in zip(jobs, done, strict=True):
        if isinstance(d, LocalizeResult):
            results.append(d)
        else:
            failed.append((p, d))
    return BatchOutcome(results, skipped, sorted(failed, key=lambda f: str(f[0])))


def _worker(log: str, out: str, task: Task, q: Any) -> LocalizeResult:
    loc = Localizer(task.osm, task.config, task.checkpoint)
    return loc.run(log, out, lambda n: q.put(n), task.topics, task.origin)


def _in_processes(
    jobs: Sequence[tuple[Path, Path, int]], task: Task, workers: int, update: Progress
) -> list[LocalizeResult | RhoTrackError]:
    """One job per log in ``workers`` spawned processes (one model each, per job)."""
    ctx = mp.get_context("spawn")
    out: list[LocalizeResult | RhoTrackError] = []
    with ctx.Manager() as mgr, ProcessPoolExecutor(workers, mp_context=ctx) as ex:
        q = mgr.Queue()
        futs: list[Future[LocalizeResult]] = [
            ex.submit(_worker, str(p), str(o), task, q) for p, o, _ in jobs
        ]
        while not all(f.done() for f in futs) or not q.empty():
            try:
                update(q.get(timeout=0.2))
            except queue.Empty:
                pass
        for f in futs:
            exc = f.exception()
            if exc is None:
                out.append(f.result())
            elif isinstance(exc, RhoTrackError):
                out.append(exc)
            else:
                raise exc
    return out


def localize_logs(*args: Any, **kwargs: Any) -> list[LocalizeResult]:
    """``localize_batch(*args, **kwargs)`` for callers that want all or nothing: the first
    failure is raised once the other logs are done."""
    b = localize_batch(*args, **kwargs)
    if b.failed:
        raise b.failed[0][1]
    return b.results
