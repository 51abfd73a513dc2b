"""``localize --engine ray``: a batch of logs on a Ray cluster (an optional extra:
``pip install 'rho-track[ray]'``).

One ``LocalizeActor`` per worker loads the checkpoint and the maps once and localizes
log after log (``ray.util.ActorPool``, in the order the workers free up); each actor writes
its results itself, atomically, where the driver says: on a cluster the logs, the map,
the checkpoint and the output folder must be on storage every node sees under the same
paths (docs/ARCHITECTURE.md, "Fleets on Ray"). ``ray.init()`` starts a local Ray with the
machine's CPUs when no address is given (``RAY_ADDRESS`` or ``--ray-address`` name a
running cluster, e.g. ``ray://head:10001`` or ``auto``). Each actor asks for one CPU and
runs torch on ``LocalizeConfig.threads`` threads. A failed log comes back as its error
and the batch goes on; results are the same bits as one-by-one runs (the same code on
the same inputs; each log's filter has its own seeded random streams).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rho_track.errors import ConfigError, RhoTrackError
from rho_track.pipeline.localize import Localizer, LocalizeResult
from rho_track.pipeline.task import Task

Done = Callable[[int], None]  # called with a job's index when it finishes


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--engine ray needs Ray: pip install 'rho-track[ray]' (or pip install ray)"
        ) from None
    return ray


class _LocalizeActor:
    """A Localizer kept alive on a Ray worker: the model is loaded once."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self.loc = Localizer(task.osm, task.config, task.checkpoint)

    def run(self, index: int, log: str, out: str) -> tuple[int, LocalizeResult | RhoTrackError]:
        try:
            return index, self.loc.run(log, out, None, self.task.topics, self.task.origin)
        except RhoTrackError as e:
            return index, e


def localize_on_ray(
    jobs: Sequence[tuple[Path, Path]],
    task: Task,
    workers: int,
    address: str | None = None,
    done: Done | None = None,
) -> list[LocalizeResult | RhoTrackError]:
    """Localize ``jobs`` (log, result) on ``workers`` actors; per job its result or error,
    in the order of ``jobs``."""
    ray = _ray()
    if not jobs:
        return []
    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=max(workers, 1), log_to_driver=False,
                         include_dashboard=False)  # fmt: skip
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ConfigError(f"cannot start or reach Ray ({address or 'local'}): {e}") from None
        started = True
    try:
        actor = ray.remote(num_cpus=1)(_LocalizeActor)
        n = max(1, min(workers, len(jobs)))
        osm = str(Path(task.osm)) if Path(task.osm).exists() else task.osm
        task_ref = ray.put(dataclasses.replace(task, osm=osm))
        actors = [actor.remote(task_ref) for _ in range(n)]
        pool = ray.util.ActorPool(actors)
        out: list[LocalizeResult | RhoTrackError | None] = [None] * len(jobs)
        work = [(i, str(p.resolve()), str(o.resolve())) for i, (p, o) in enumerate(jobs)]
        for i, res in pool.map_unordered(lambda a, j: a.run.remote(j[0], j[1], j[2]), work):
            out[i] = res
            if done is not None:
                done(i)
        return [r for r in out if r is not None]
    finally:
        if started:
            ray.shutdown()
