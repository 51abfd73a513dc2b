"""``rho-track localize``: sequence logs in, localized MCAP logs out (docs/ARCHITECTURE.md).

``localize(log, osm, out)`` streams one log frame by frame
(``rho_track.pipeline.sequential``: per_frame volume on the GPS tile, the filter's
volume on the tile around its prediction, one view encoding for both), smooths at the end
(GTSAM batch, initialized from the filter) and writes a new MCAP atomically: the input
topics copied through (re-encoded as Foxglove protobuf when the input is a ROS 2 log) plus,
each with the frame's own timestamp,

    /rho/pose/per_frame, /rho/fix/per_frame    foxglove.PoseInFrame ("map") + LocationFix
    /rho/pose/filtered,  /rho/fix/filtered     the online filter's estimate
    /rho/pose/smoothed,  /rho/fix/smoothed     the GTSAM smoother's (unless smooth="none")
    /rho/particles                             foxglove.PosesInFrame (particles_topic > 0)
    /rho/likelihood                            foxglove.Grid (map frame) of the filter
                                               volume's position marginal, max 1
                                               (likelihood_topic)
    /tf                                        foxglove.FrameTransforms map -> odom ->
                                               base_link per frame, base_link -> camera, gps
    /rho/map                                   foxglove.Grid, the OSM raster around the result
    /rho/log                                   foxglove.Log: the run's counts and timings

(``output_format="ros2"``, ``--output-format ros2``: the same topics as ROS 2 messages and
a map -> odom -> base_link transform tree, ``rho_track.pipeline.outputs``).

Fix covariances: per_frame the spread of the volume's position marginal about the
estimate, filtered the filter's, smoothed GTSAM's marginal covariance at the solution;
altitude variance 1e4 m^2 (not estimated).
The ``rho_track.sequence`` metadata keeps the input's and adds ``localize`` (JSON: map,
checkpoint, settings), which ``rho-track report`` reads.

``localize_logs`` runs several logs, in ``workers`` processes (spawned), with one progress
bar over all frames. Torch threads: ``threads`` per process, 1 by default, measured on the
2-core machine (bench/README.md): the tiny model's small convolutions and FFTs gain little
from a second thread, and lose badly when anything else is running (threads waiting for
each other at every op); use ``workers`` to use more cores. Memory does not grow with the length
of a log except for a few numbers per frame kept for the smoother.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import queue
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from filters.particle import ParticleFilterConfig
from filters.trackers import Tracker, make_tracker
from rho_track import __version__
from rho_track._logger import logger
from rho_track.errors import ConfigError, RhoTrackError
from rho_track.io_utils import writable_folder
from rho_track.model.checkpoint import load_checkpoint, shipped_checkpoint
from rho_track.osm.map import OsmMap, load_map
from rho_track.pipeline.outputs import OUTPUT_FORMATS, ResultWriter, open_result
from rho_track.pipeline.resume import FrameOutputs, ResumeState, fingerprint
from rho_track.pipeline.sequential import FrameResult, SequentialConfig, SequentialEstimator
from rho_track.pipeline.volumes import VolumeMatcher, position_marginal
from sequences import SequenceMeta, open_log
from sequences.log.bag import BAG_METADATA
from sequences.visual_odometry import VisualOdometry, VoConfig

F64 = NDArray[np.float64]
Progress = Callable[[int], None]
FILTERS = ("particle", "grid", "none")
ODOMETRY = ("auto", "log", "vo", "none")
SMOOTHERS = ("gtsam", "none")


@dataclass(frozen=True)
class LocalizeConfig:
    filter: str = "particle"  # particle | grid | none
    smooth: str = "gtsam"  # gtsam | none
    num_rotations: int = 64  # yaw bins of every volume (multiple of 4)
    num_particles: int = ParticleFilterConfig.num_particles  # the filter's own default
    particles_topic: int = 0  # particles per frame on /rho/particles (0: off)
    # frames between checkpoints beside the output (an interrupted log resumes; 0: off)
    checkpoint_every: int = 50
    likelihood_topic: bool = False  # /rho/likelihood
    seed: int = 0  # the filter's Generator
    threads: int = 1  # torch threads per process (0: torch's default); see the docstring
    output_format: str = "foxglove"  # foxglove | ros2 (rho_track.pipeline.outputs)
    # log: the log's /odom (none: the motion model) | vo: visual odometry from the images |
    # auto: log if the log has /odom, else vo | none. Not auto by default: at the model's
    # 512 x 256 VO is too rough to beat the motion model (bench/README.md, Visual odometry)
    odometry: str = "log"
    vo: VoConfig = field(default_factory=VoConfig)  # visual odometry (sequences.visual_odometry)
    tracking: SequentialConfig = field(default_factory=SequentialConfig)

    def __post_init__(self) -> None:
        if self.filter not in FILTERS:
            raise ConfigError(f"--filter {self.filter!r} not in {', '.join(FILTERS)}")
        if self.smooth not in SMOOTHERS:
            raise ConfigError(f"--smooth {self.smooth!r} not in {', '.join(SMOOTHERS)}")
        if self.num_rotations <= 0 or self.num_rotations % 4:
            raise ConfigError(
                f"num_rotations must be a positive multiple of 4: {self.num_rotations}"
            )
        if self.output_format not in OUTPUT_FORMATS:
            raise ConfigError(
                f"--output-format {self.output_format!r} not in {', '.join(OUTPUT_FORMATS)}"
            )
        if self.odometry not in ODOMETRY:
            raise ConfigError(f"--odometry {self.odometry!r} not in {', '.join(ODOMETRY)}")
        if self.threads < 0:
            raise ConfigError(f"threads must be >= 0: {self.threads}")
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every must be >= 0: {self.checkpoint_every}")
        if self.num_particles < 100:
            raise ConfigError(f"num_particles must be at least 100: {self.num_particles}")


@dataclass(frozen=True)
class LocalizeResult:
    log: Path
    path: Path
    counts: dict[str, int]
    timings: dict[str, float]  # seconds per stage, wall_s, frames_per_s

    def lines(self) -> list[str]:
        c, t = self.counts, self.timings
        return [
            f"wrote {self.path} ({c.get('frames', 0)} frames, {t['frames_per_s']:.2f} frames/s; "
            f"per_frame {c.get('per_frame', 0)}, filtered {c.get('filtered', 0)}, "
            f"smoothed {c.get('smoothed', 0)})"
        ]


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


class Localizer:
    """A loaded checkpoint and maps (cached per ENU origin) for any number of logs."""

    def __init__(
        self,
        osm: str | os.PathLike[str],
        config: LocalizeConfig = LocalizeConfig(),
        checkpoint: str | os.PathLike[str] | None = None,
    ) -> None:
        self.osm = osm
        self.config = config
        self.checkpoint = Path(checkpoint) if checkpoint is not None else shipped_checkpoint()
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        model, blob = load_checkpoint(self.checkpoint)
        self.temperature = float(blob.get("temperature", 1.0))
        self.matcher = VolumeMatcher(
            model, self.temperature, config.num_rotations, blob.get("temperature_pinhole")
        )
        tc = config.tracking
        if tc.per_frame_half_size_m is None:
            tc = dataclasses.replace(tc, per_frame_half_size_m=model.cfg.tile_half_size_m)
        self.tracking = dataclasses.replace(tc, smooth=config.smooth != "none")
        self._maps: dict[tuple[float, float], OsmMap] = {}

    def map_for(self, meta: SequenceMeta) -> OsmMap:
        key = (meta.origin_lat, meta.origin_lon)
        if key not in self._maps:
            self._maps[key] = load_map(self.osm, origin=key)
        return self._maps[key]

    def _settings(self, osm_map: OsmMap) -> dict[str, Any]:
        c = self.config
        return {
            "version": __version__,
            "osm": str(osm_map.path),
            "checkpoint": str(self.checkpoint),
            "temperature": self.temperature,
            "temperature_pinhole": self.matcher.temperature_pinhole,
            "filter": c.filter,
            "smooth": c.smooth,
            "num_rotations": c.num_rotations,
            "adaptive_tile": self.tracking.adaptive_tile,
            "per_frame_half_size_m": self.tracking.per_frame_half_size_m,
        }

    def run(
        self,
        log: str | os.PathLike[str],
        out: str | os.PathLike[str],
        progress: Progress | None = None,
        topics: Mapping[str, str] | None = None,
        origin: tuple[float, float] | None = None,
    ) -> LocalizeResult:
        """Localize ``log`` into ``out``; ``topics`` (role -> topic) and ``origin`` (lat,
        lon) say how to read it (sequences.open_log). With ``config.checkpoint_every``
        > 0 the run is checkpointed beside ``out`` and an interrupted run of the same log
        and settings resumes from its last checkpoint (``rho_track.pipeline.resume``)."""
        t_start = time.perf_counter()
        reader = open_log(log, topics=topics, origin=origin)
        osm_map = self.map_for(reader.meta)
        c = self.config
        tracker = None
        spawn = None
        if c.filter != "none":
            rng = np.random.default_rng(np.random.SeedSequence([c.seed, 7]))
            tracker = make_tracker(c.filter, rng, c.num_particles, c.tracking.noise)
            spawn = _Spawner(c, np.random.default_rng(np.random.SeedSequence([c.seed, 8])))
        seq = SequentialEstimator(
            osm_map, self.matcher, tracker, self.tracking, spawn,
            np.random.default_rng(np.random.SeedSequence([c.seed, 9])),
        )  # fmt: skip
        enu = osm_map.frame
        meta = reader.meta
        odometry = c.odometry
        if odometry == "auto":
            odometry = "log" if reader.has_role("odom") else "vo"
        vo = VisualOdometry(c.vo) if odometry == "vo" else None
        settings = {**self._settings(osm_map), "odometry": odometry}
        extra = {**meta.extra, "localize": json.dumps(settings)}
        if odometry != "log":  # the result's /odom is what the filter used
            extra["odometry_source"] = "visual_odometry" if vo else "none"
        out_meta = dataclasses.replace(meta, extra=extra)
        key = fingerprint(log, {**settings, "config": dataclasses.asdict(c), "topics": topics,
                                "origin": origin})  # fmt: skip
        ckpt = ResumeState(out, key, c.checkpoint_every)
        saved = ckpt.load() if c.checkpoint_every > 0 else None
        if saved is not None:  # replaying the first frames touches no state: restore now
            logger.info("%s: resuming from frame %d (%s)", log, saved["frames"], ckpt.folder)
            seq.restore(saved["estimator"])
            if spawn is not None:
                spawn.rng = saved["spawn_rng"]
            vo = saved["vo"]
        last_t = 0
        done = False
        try:
            with open_result(c.output_format, out, out_meta, enu) as w:
                if c.checkpoint_every > 0:
                    ckpt.open()
                frames = iter(reader)
                index = 0
                while True:
                    try:
                        frame = next(frames, None)
                    except RhoTrackError as e:  # damage mid-log: keep what was localized
                        logger.warning(
                            "%s; localized the %d frame(s) before it", e, seq.counts["frames"]
                        )
                        seq.counts["stopped_early"] += 1
                        break
                    if frame is None:
                        break
                    t = frame.timestamp_ns
                    last_t = t
                    if index < len(ckpt.replay):  # before the checkpoint: written again
                        o = ckpt.replay[index]
                        if o.odom_replaced:
                            frame = dataclasses.replace(frame, odom=o.odom)
                        w.write_frame(frame)
                        _emit(w, t, o)
                    else:
                        replaced = odometry != "log"
                        if replaced:
                            frame = dataclasses.replace(frame, odom=vo.step(frame) if vo else None)
                        w.write_frame(frame)
                        r = seq.step(frame)
                        o = self._outputs(r, seq.tracker, frame.odom, replaced)
                        _emit(w, t, o)
                        if c.checkpoint_every > 0:
                            ckpt.append(o)
                            if ckpt.due():
                                ckpt.save({"estimator": seq.state(), "vo": vo,
                                           "spawn_rng": spawn.rng if spawn else None})  # fmt: skip
                    index += 1
                    if progress is not None:
                        progress(1)
                stats = reader.stats
                if stats is not None:
                    seq.counts["undecodable"] += stats.skipped.get("image: does not decode", 0)
                    seq.counts["nan_fix"] += stats.skipped.get("gps: NaN values", 0)
                if seq.counts["with_volume"] == 0:
                    raise RhoTrackError(
                        f"{log}: no frame could be localized on {osm_map.path} "
                        f"({seq.counts['frames']} frames, {seq.counts['off_map']} off the map)"
                    )
                if self.tracking.smooth:
                    sm = seq.smooth()
                    if sm is not None:
                        for ts, pose, cov in zip(*sm, strict=True):
                            w.write_track("smoothed", ts, pose, cov)
                w.write_map(osm_map)
                wall = time.perf_counter() - t_start
                counts = {k: int(v) for k, v in sorted(seq.counts.items())}
                timings = {k: round(float(v), 3) for k, v in sorted(seq.timings.items())}
                timings["wall_s"] = round(wall, 3)
                timings["frames_per_s"] = round(counts.get("frames", 0) / max(wall, 1e-9), 3)
                summary: dict[str, Any] = {"counts": counts, "timings_s": timings,
                                           "settings": settings}  # fmt: skip
                if saved is not None:
                    summary["resumed_from_frame"] = int(saved["frames"])
                if vo is not None:
                    summary["visual_odometry"] = dict(sorted(vo.stats.items()))
                no_odom = counts.get("no_odometry", 0)
                if seq.tracker is not None and no_odom < counts.get("frames", 0):
                    # the filter's estimate of the odometry's scale factor (the smoother's)
                    summary["estimates"] = {
                        "odometry_scale": round(seq.tracker.odometry_scale(), 4)
                    }
                w.write_summary(last_t, summary)
            done = True
        finally:
            ckpt.close(done)
        _warn(Path(log), counts)
        return LocalizeResult(Path(log), Path(out), counts, timings)

    def _outputs(
        self, r: FrameResult, tracker: Any, odom: F64 | None, replaced: bool
    ) -> FrameOutputs:
        c = self.config
        o = FrameOutputs(odom=odom, odom_replaced=replaced)
        if r.per_frame is not None:
            cov = None
            if r.per_frame_cov is not None:
                cov = np.full((3, 3), np.nan)  # position only: the yaw spread is not kept
                cov[:2, :2] = r.per_frame_cov
            o.tracks.append(("per_frame", r.per_frame, cov))
        if r.filtered is not None:
            o.tracks.append(("filtered", r.filtered.pose, r.filtered.covariance))
        if c.particles_topic > 0 and tracker is not None:
            o.particles = tracker.sample_poses(c.particles_topic)
        if c.likelihood_topic and r.volume is not None and r.tile is not None:
            o.likelihood = (position_marginal(r.volume), r.tile.grid)
        return o


class _Spawner:
    """A fresh tracker for the GPS hypothesis, from its own random stream (picklable, so
    a checkpoint carries the stream)."""

    def __init__(self, config: LocalizeConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng

    def __call__(self) -> Tracker:
        c = self.config
        return make_tracker(c.filter, self.rng, c.num_particles, c.tracking.noise)


def _emit(w: ResultWriter, t: int, o: FrameOutputs) -> None:
    """The per-frame outputs of one frame (live or replayed from a checkpoint)."""
    for track, pose, cov in o.tracks:
        w.write_track(track, t, pose, cov)
    if o.particles is not None:
        w.write_particles(t, o.particles)
    if o.likelihood is not None:
        w.write_likelihood(t, *o.likelihood)


_WARNINGS = {
    "no_gps": "have no GPS fix (per_frame used the filter's tile)",
    "nan_fix": "had a NaN GPS fix (dropped)",
    "no_odometry": "have no odometry (constant-velocity prediction)",
    "off_map": "fall off the map (no volume; the filter only predicted)",
    "undecodable": "have an image that does not decode (skipped)",
    "pinhole_without_calibration": "are pinhole images without calibration (no volume)",
    "no_gps_no_filter": "have neither GPS nor a filter to place a tile (skipped)",
}


def _warn(log: Path, counts: dict[str, int]) -> None:
    n = counts.get("frames", 0)
    for key, what in _WARNINGS.items():
        if counts.get(key):
            logger.warning("%s: %d of %d frame(s) %s", log, counts[key], n, what)


def localize(
    log: str | os.PathLike[str],
    osm: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: LocalizeConfig = LocalizeConfig(),
    checkpoint: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    topics: Mapping[str, str] | None = None,
    origin: tuple[float, float] | None = None,
) -> LocalizeResult:
    """Localize one log (see the module docstring); returns what was written."""
    return Localizer(osm, config, checkpoint).run(log, out, progress, topics, origin)


def _worker(
    log: str,
    osm: str,
    out: str,
    config: LocalizeConfig,
    checkpoint: str | None,
    q: Any,
    topics: Mapping[str, str] | None,
    origin: tuple[float, float] | None,
) -> LocalizeResult:
    return localize(log, osm, out, config, checkpoint, lambda n: q.put(n), topics, origin)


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
    """Localize a batch of logs (``output_paths`` names the outputs): ``workers`` local
    processes, or one Ray actor per worker (``engine="ray"``, ``rho_track.pipeline.
    ray_engine``). The checkpoint, the map, the output folders and every log are checked
    before any work; a log that cannot be opened or fails later is recorded in the outcome
    and the batch goes on. ``skip_done``: logs whose result is complete (``batch.is_done``)
    are not localized again."""
    from rho_track._progress import progress_bar
    from rho_track.pipeline.batch import is_done

    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    if engine not in ENGINES:
        raise ConfigError(f"--engine {engine!r} not in {', '.join(ENGINES)}")
    paths = [Path(p) for p in logs]
    outs = output_paths(paths, out)
    for folder in sorted({o.parent for o in outs}):
        writable_folder(folder)  # before any work: a read-only folder fails here, in one line
    ckpt = None if checkpoint is None else str(checkpoint)
    loc = Localizer(osm, config, ckpt)  # checks the checkpoint and the map before any work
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
    results: list[LocalizeResult] = []
    total = sum(n for _, _, n in jobs)
    with progress_bar(total, "localize", disable=not progress or not jobs) as bar:
        if engine == "ray":
            from rho_track.pipeline.ray_engine import localize_on_ray

            done = localize_on_ray(
                [(p, o) for p, o, _ in jobs], osm, config, ckpt, workers, topics, origin,
                ray_address, lambda i: bar.update(jobs[i][2]),
            )  # fmt: skip
        elif workers == 1 or len(jobs) <= 1:
            done = []
            for p, o, _ in jobs:
                try:
                    done.append(loc.run(p, o, bar.update, topics, origin))
                except RhoTrackError as e:
                    done.append(e)
        else:
            done = _in_processes(jobs, osm, config, ckpt, workers, topics, origin, bar.update)
    for (p, _, _), d in zip(jobs, done, strict=True):
        if isinstance(d, LocalizeResult):
            results.append(d)
        else:
            failed.append((p, d))
    return BatchOutcome(results, skipped, sorted(failed, key=lambda f: str(f[0])))


def _in_processes(
    jobs: Sequence[tuple[Path, Path, int]],
    osm: str | os.PathLike[str],
    config: LocalizeConfig,
    ckpt: str | None,
    workers: int,
    topics: Mapping[str, str] | None,
    origin: tuple[float, float] | None,
    update: Progress,
) -> list[LocalizeResult | RhoTrackError]:
    """One job per log in ``workers`` spawned processes (one model each, per job)."""
    ctx = mp.get_context("spawn")
    out: list[LocalizeResult | RhoTrackError] = []
    with ctx.Manager() as mgr, ProcessPoolExecutor(workers, mp_context=ctx) as ex:
        q = mgr.Queue()
        futs: list[Future[LocalizeResult]] = [
            ex.submit(_worker, str(p), str(osm), str(o), config, ckpt, q, topics, origin)
            for p, o, _ in jobs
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


def localize_logs(
    logs: Sequence[str | os.PathLike[str]],
    osm: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: LocalizeConfig = LocalizeConfig(),
    checkpoint: str | os.PathLike[str] | None = None,
    workers: int = 1,
    progress: bool = True,
    topics: Mapping[str, str] | None = None,
    origin: tuple[float, float] | None = None,
) -> list[LocalizeResult]:
    """``localize_batch`` for callers that want all or nothing: the first failure is
    raised once the other logs are done."""
    b = localize_batch(logs, osm, out, config, checkpoint, workers, progress, topics, origin)
    if b.failed:
        raise b.failed[0][1]
    return b.results
