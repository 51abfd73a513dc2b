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

Batches of logs (``workers`` processes, or Ray) are ``rho_track.pipeline.batch``'s.
Torch threads: ``threads`` per process, 1 by default, measured on the 2-core machine
(bench/README.md): the tiny model's small convolutions and FFTs gain little from a second
thread, and lose badly when anything else is running (threads waiting for each other at
every op); use ``workers`` to use more cores. Memory does not grow with the length of a
log except for a few numbers per frame kept for the smoother.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from filters.trackers import Tracker
from rho_track._logger import logger
from rho_track._version import __version__
from rho_track.errors import ConfigError, RhoTrackError
from rho_track.model.checkpoint import load_checkpoint, shipped_checkpoint, uncalibrated
from rho_track.osm.map import OsmMap, load_map
from rho_track.pipeline.global_search import (
    FineCheck,
    GlobalSearch,
    MapFeatures,
    default_cache_dir,
    map_features,
)
from rho_track.pipeline.outputs import OUTPUT_FORMATS, FrameOutputs, ResultWriter, open_result
from rho_track.pipeline.resume import ResumeState, fingerprint
from rho_track.pipeline.sequential import FrameResult, SequentialConfig, SequentialEstimator
from rho_track.pipeline.volumes import VolumeMatcher, position_marginal
from sequences import Frame, LogReader, SequenceMeta, open_log
from sequences.visual_odometry import VisualOdometry, VoConfig

F64 = NDArray[np.float64]
Progress = Callable[[int], None]
FILTERS = ("particle", "grid", "none")
ODOMETRY = ("auto", "log", "vo", "none")
SMOOTHERS = ("gtsam", "none")


@dataclass(frozen=True)
class LocalizeConfig:
    filter: str = "particle"  # particle | grid | none (settings: tracking.filter / .grid)
    smooth: str = "gtsam"  # gtsam | none (settings: tracking.smoother)
    num_rotations: int = 64  # yaw bins of every volume (multiple of 4)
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
    cache_dir: str | None = None  # the map features of the whole-map search (None: default)
    tracking: SequentialConfig = field(default_factory=SequentialConfig)

    def __post_init__(self) -> None:
        for flag, value, choices in (
            ("--filter", self.filter, FILTERS),
            ("--smooth", self.smooth, SMOOTHERS),
            ("--output-format", self.output_format, OUTPUT_FORMATS),
            ("--odometry", self.odometry, ODOMETRY),
        ):
            if value not in choices:
                raise ConfigError(f"{flag} {value!r} not in {', '.join(choices)}")
        if self.num_rotations <= 0 or self.num_rotations % 4:
            raise ConfigError(
                f"num_rotations must be a positive multiple of 4: {self.num_rotations}"
            )
        for name in ("threads", "checkpoint_every", "particles_topic"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0: {getattr(self, name)}")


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


@dataclass
class _Run:
    """One log being localized: its reader, estimator, odometry source and checkpoint."""

    log: str | os.PathLike[str]
    reader: LogReader
    osm_map: OsmMap
    seq: SequentialEstimator
    spawn: _Spawner | None
    vo: VisualOdometry | None
    odometry: str  # log | vo | none
    settings: dict[str, Any]
    ckpt: ResumeState
    saved: dict[str, Any] | None


def _trained_heights(header: dict[str, Any]) -> tuple[float, float] | None:
    """The checkpoint info's ``camera_heights_m`` as ``(lo, hi)``; None when absent or not
    two finite numbers (a file's info is data, never trusted to be well formed)."""
    v = (header.get("info") or {}).get("camera_heights_m")
    if not isinstance(v, list | tuple) or len(v) != 2:
        return None
    try:
        lo, hi = float(v[0]), float(v[1])
    except (TypeError, ValueError):
        return None
    return (lo, hi) if math.isfinite(lo) and math.isfinite(hi) and lo <= hi else None


HEIGHT_SLACK_M = 0.25  # a log's camera this far outside the training heights is warned of


def height_warning(height_m: float | None, trained: tuple[float, float] | None) -> str | None:
    """Why a checkpoint trained on cameras ``trained`` (lo, hi) m above the ground may
    misplace a log's camera at ``height_m`` (None when it is within HEIGHT_SLACK_M of them,
    or either is unknown): a model's depth comes in part from where the ground meets the
    image, which moves with the camera's height (a pinhole model trained on 2.0-2.6 m views
    puts a 1.5 m dashcam about a metre behind itself; bench/README.md, "The dashcam's
    height")."""
    if trained is None or height_m is None or not math.isfinite(height_m) or height_m <= 0:
        return None
    lo, hi = trained
    if lo - HEIGHT_SLACK_M <= height_m <= hi + HEIGHT_SLACK_M:
        return None
    return (
        f"the camera is {height_m:.2f} m above the ground, the checkpoint was trained on "
        f"cameras {lo:.1f}-{hi:.1f} m up: its estimates may be off along the view (train "
        "one at this height: rho-track synth-dataset --camera-heights)"
    )


def calibration_warning(info: dict[str, Any]) -> str | None:
    """Why a checkpoint's volumes may be weighed wrongly on a pinhole log (None when its
    info records both calibrations): the filter weighs a frame by its tempered volume, and
    on pinhole frames the relocalization's thresholds scale by the panoramas' temperature
    over the pinhole one (``VolumeMatcher.evidence_scale``; with the panoramas' left at 1.0
    the benchmark's kidnappings relocalized 10-20 frames late; bench/README.md, "The
    pinhole checkpoint: tiny_v9 epoch 25")."""
    missing = uncalibrated(info)
    if not missing:
        return None
    cams = " and ".join({"panorama": "panoramas", "pinhole": "pinhole frames"}[c] for c in missing)
    return (
        f"the checkpoint's temperature for {cams} is not calibrated: the "
        "filter and the relocalization weigh its volumes as if it were (rho-track "
        "calibrate --variations all, then --camera pinhole)"
    )


@dataclass
class _Model:
    """A loaded checkpoint: its matcher and the tracking settings its tiles imply."""

    checkpoint: Path
    matcher: VolumeMatcher
    temperature: float
    tracking: SequentialConfig
    camera_heights_m: tuple[float, float] | None = None  # of its training data, if recorded
    uncalibrated: str | None = None  # on pinhole logs, ``calibration_warning``


class Localizer:
    """Loaded checkpoints and maps (cached per ENU origin) for any number of logs. Without
    ``checkpoint`` each log gets the shipped checkpoint of its camera model
    (``shipped_checkpoint``); with it, every log gets that one."""

    def __init__(
        self,
        osm: str | os.PathLike[str],
        config: LocalizeConfig = LocalizeConfig(),
        checkpoint: str | os.PathLike[str] | None = None,
    ) -> None:
        self.osm = osm
        self.config = config
        self._checkpoint = Path(checkpoint) if checkpoint is not None else None
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        self._models: dict[Path, _Model] = {}
        self._maps: dict[tuple[float, float], OsmMap] = {}
        # the search's features per (checkpoint, map, area)
        self._features: dict[tuple[Path, int, object], MapFeatures] = {}
        # the panoramic (or the given) checkpoint, loaded before any log is read; its
        # parts for callers that match frames themselves
        m = self.model_for("equirectangular")
        self.checkpoint, self.matcher, self.temperature = m.checkpoint, m.matcher, m.temperature
        self.tracking = m.tracking

    def model_for(self, camera_model: str) -> _Model:
        """The checkpoint that matches a log of ``camera_model`` (loaded once)."""
        path = self._checkpoint or shipped_checkpoint(camera_model)
        if path not in self._models:
            model, blob = load_checkpoint(path)
            temperature = float(blob.get("temperature", 1.0))
            matcher = VolumeMatcher(
                model, temperature, self.config.num_rotations, blob.get("temperature_pinhole")
            )
            tc = self.config.tracking
            if tc.tiles.per_frame_half_size_m is None:
                half = model.cfg.tile_half_size_m
                tc = dataclasses.replace(
                    tc, tiles=dataclasses.replace(tc.tiles, per_frame_half_size_m=half)
                )
            self._models[path] = _Model(path, matcher, temperature, tc, _trained_heights(blob),
                                        calibration_warning(blob.get("info") or {}))  # fmt: skip
        return self._models[path]

    def map_for(self, meta: SequenceMeta) -> OsmMap:
        key = (meta.origin_lat, meta.origin_lon)
        if key not in self._maps:
            self._maps[key] = load_map(self.osm, origin=key)
        return self._maps[key]

    def global_search(self, osm_map: OsmMap, m: _Model | None = None) -> GlobalSearch:
        """A search on ``osm_map`` (the whole map, ``tracking.search.area``, or near
        ``tracking.initial_xy``) with ``m``'s checkpoint (the panoramic one by default);
        its features made once, cached on disk."""
        m = m or self.model_for("equirectangular")
        tc = m.tracking
        area = tc.search.area_for(tc.initial_xy)
        key = (m.checkpoint, id(osm_map), area)
        if key not in self._features:
            cache = self.config.cache_dir or default_cache_dir()
            try:
                self._features[key] = map_features(m.matcher.model, osm_map, tc.search, cache, area)
            except ValueError as e:
                raise ConfigError(f"tracking.search: {e}") from None
        s = tc.search
        half = float(m.matcher.cfg.tile_half_size_m)
        check = FineCheck(m.matcher, osm_map, half, s.verify_m) if s.verify_m > 0 else None
        return GlobalSearch(
            self._features[key], m.matcher.model, m.temperature, s, tc.noise.odometry, check
        )

    def _settings(self, osm_map: OsmMap, m: _Model) -> dict[str, Any]:
        c = self.config
        return {
            "version": __version__,
            "osm": str(osm_map.path),
            "checkpoint": str(m.checkpoint),
            "temperature": m.temperature,
            "temperature_pinhole": m.matcher.temperature_pinhole,
            "filter": c.filter,
            "smooth": c.smooth,
            "num_rotations": c.num_rotations,
            "adaptive_tile": m.tracking.tiles.adaptive,
            "per_frame_half_size_m": m.tracking.tiles.per_frame_half_size_m,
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
        run = self._start(log, out, topics, origin)
        c = self.config
        meta = run.reader.meta
        extra = {**meta.extra, "localize": json.dumps(run.settings)}
        if run.odometry != "log":  # the result's /odom is what the filter used
            extra["odometry_source"] = "visual_odometry" if run.vo else "none"
        out_meta = dataclasses.replace(meta, extra=extra)
        done = False
        try:
            with open_result(c.output_format, out, out_meta, run.osm_map.frame) as w:
                if c.checkpoint_every > 0:
                    run.ckpt.open()
                last_t = 0
                for index, frame in enumerate(self._frames(run)):
                    last_t = frame.timestamp_ns
                    self._frame(run, w, frame, index)
                    if progress is not None:
                        progress(1)
                counts, timings = self._finish(run, w, last_t, t_start)
            done = True
        finally:
            run.ckpt.close(done)
        _warn(Path(log), counts)
        return LocalizeResult(Path(log), Path(out), counts, timings)

    def _start(
        self,
        log: str | os.PathLike[str],
        out: str | os.PathLike[str],
        topics: Mapping[str, str] | None,
        origin: tuple[float, float] | None,
    ) -> _Run:
        """Open the log, build the estimator, restore a checkpoint of the same run."""
        reader = open_log(log, topics=topics, origin=origin)
        osm_map = self.map_for(reader.meta)
        m = self.model_for(reader.meta.camera_model)
        unlike = height_warning(reader.meta.camera_height_m, m.camera_heights_m)
        if unlike:
            logger.warning("%s: %s (%s)", log, unlike, m.checkpoint.name)
        if m.uncalibrated and reader.meta.camera_model == "pinhole":
            logger.warning("%s: %s (%s)", log, m.uncalibrated, m.checkpoint.name)
        c = self.config
        tracker = spawn = None
        if c.filter != "none":
            rng = np.random.default_rng(np.random.SeedSequence([c.seed, 7]))
            tracker = m.tracking.tracker(c.filter, rng)
            spawn_rng = np.random.default_rng(np.random.SeedSequence([c.seed, 8]))
            spawn = _Spawner(m.tracking, c.filter, spawn_rng)
        seq = SequentialEstimator(
            osm_map, m.matcher, tracker, m.tracking, spawn,
            np.random.default_rng(np.random.SeedSequence([c.seed, 9])),
            smooth_records=c.smooth != "none",
            searcher=(lambda: self.global_search(osm_map, m)) if tracker is not None else None,
        )  # fmt: skip
        odometry = c.odometry
        if odometry == "auto":
            odometry = "log" if reader.has_role("odom") else "vo"
        vo = VisualOdometry(c.vo, reader.meta.camera_height_m) if odometry == "vo" else None
        settings = {**self._settings(osm_map, m), "odometry": odometry}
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
        return _Run(log, reader, osm_map, seq, spawn, vo, odometry, settings, ckpt, saved)

    @staticmethod
    def _frames(run: _Run) -> Iterator[Frame]:
        """The log's frames; damage mid-log ends them with a warning (the frames before it
        are localized and written)."""
        frames = iter(run.reader)
        while True:
            try:
                frame = next(frames, None)
            except RhoTrackError as e:
                logger.warning("%s; localized the %d frame(s) before it", e,
                               run.seq.counts["frames"])  # fmt: skip
                run.seq.counts["stopped_early"] += 1
                return
            if frame is None:
                return
            yield frame

    def _frame(self, run: _Run, w: ResultWriter, frame: Frame, index: int) -> None:
        """Frame ``index``: written again from the checkpoint's record, or localized."""
        ckpt, seq = run.ckpt, run.seq
        if index < len(ckpt.replay):  # before the checkpoint: written again
            o = ckpt.replay[index]
            if o.odom_replaced:
                frame = dataclasses.replace(frame, odom=o.odom)
            w.write_frame(frame)
            o.write(w, frame.timestamp_ns)
            return
        replaced = run.odometry != "log"
        if replaced:
            frame = self._visual_odometry(run, frame)
        w.write_frame(frame)
        r = seq.step(frame)
        if run.vo is not None:  # without GPS, the localized track scales VO
            run.vo.follow(r.filtered.pose[:2] if r.filtered and r.state == "localized" else None)
        o = self._outputs(r, seq.tracker, frame.odom, replaced)
        o.write(w, frame.timestamp_ns)
        if self.config.checkpoint_every > 0:
            ckpt.append(o)
            if ckpt.due() and seq.search is None:  # not mid-search: its belief is the map's size
                ckpt.save({"estimator": seq.state(), "vo": run.vo,
                           "spawn_rng": run.spawn.rng if run.spawn else None})  # fmt: skip

    def _finish(
        self, run: _Run, w: ResultWriter, last_t: int, t_start: float
    ) -> tuple[dict[str, int], dict[str, float]]:
        """The smoothed track, the map and the summary record; returns the counts and the
        timings."""
        seq = run.seq
        stats = run.reader.stats
        if stats is not None:
            seq.counts["undecodable"] += stats.skipped.get("image: does not decode", 0)
            seq.counts["nan_fix"] += stats.skipped.get("gps: NaN values", 0)
        if seq.counts["with_volume"] == 0:
            raise RhoTrackError(
                f"{run.log}: no frame could be localized on {run.osm_map.path} "
                f"({seq.counts['frames']} frames, {seq.counts['off_map']} off the map)"
            )
        sm = seq.smooth() if seq.smooth_records else None
        if sm is not None:
            for ts, pose, cov in zip(sm.timestamps_ns, sm.poses, sm.covariances, strict=True):
                FrameOutputs(tracks=[("smoothed", pose, cov)]).write(w, ts)
        w.write_map(run.osm_map)
        wall = time.perf_counter() - t_start
        counts = {k: int(v) for k, v in sorted(seq.counts.items())}
        timings = {k: round(float(v), 3) for k, v in sorted(seq.timings.items())}
        timings["wall_s"] = round(wall, 3)
        timings["frames_per_s"] = round(counts.get("frames", 0) / max(wall, 1e-9), 3)
        summary: dict[str, Any] = {"counts": counts, "timings_s": timings,
                                   "settings": run.settings}  # fmt: skip
        if run.saved is not None:
            summary["resumed_from_frame"] = int(run.saved["frames"])
        if run.vo is not None:
            summary["visual_odometry"] = dict(sorted(run.vo.stats.items()))
            summary["visual_odometry_scale"] = dict(sorted(run.vo.scale_stats.items()))
        if seq.tracker is not None and counts.get("no_odometry", 0) < counts.get("frames", 0):
            # the odometry's scale factor: the filter's estimate and the smoother's
            est = {"odometry_scale": round(seq.tracker.odometry_scale(), 4)}
            if sm is not None:
                est["smoothed_odometry_scale"] = round(sm.odometry_scale, 4)
            summary["estimates"] = est
        w.write_summary(last_t, summary)
        return counts, timings

    def _visual_odometry(self, run: _Run, frame: Frame) -> Frame:
        """The frame with its VO pose as odometry (none: without VO). ``--gps off``: VO
        never sees the fixes. Its scale: GPS's, else the ground's at the log's camera
        height (``VoConfig.ground_scale``), else the localized track's step
        (``VisualOdometry.follow``, ``track_scale``); without any, the increment's length
        is unknown and the frame says so (``extra["odom_unscaled"]``: the filters then move
        as without odometry, the search takes only its direction and turn)."""
        vo = run.vo
        if vo is None:
            return dataclasses.replace(frame, odom=None)
        seen = frame if self.config.tracking.use_gps else dataclasses.replace(frame, gps=None)
        scaled = vo.has_gps_scale or vo.has_ground_scale
        step = None if scaled or not vo.cfg.track_scale else vo.followed_step_m
        out = dataclasses.replace(frame, odom=vo.step(seen, step))
        if vo.last is not None and vo.last.scale_source == "prior":
            out.extra = {**frame.extra, "odom_unscaled": True}
        return out

    def _outputs(
        self, r: FrameResult, tracker: Any, odom: F64 | None, replaced: bool
    ) -> FrameOutputs:
        c = self.config
        o = FrameOutputs(odom=odom, odom_replaced=replaced, state=r.state)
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

    def __init__(self, tracking: SequentialConfig, kind: str, rng: np.random.Generator) -> None:
        self.tracking = tracking
        self.kind = kind
        self.rng = rng

    def __call__(self) -> Tracker:
        return self.tracking.tracker(self.kind, self.rng)


_WARNINGS = {
    "no_gps": "have no GPS fix (per_frame used the filter's tile)",
    "nan_fix": "had a NaN GPS fix (dropped)",
    "no_odometry": "have no odometry (constant-velocity prediction)",
    "odometry_unscaled": "have visual odometry without a scale yet (no GPS; moved as without)",
    "off_map": "fall off the map (no volume; the filter only predicted)",
    "gps_off_map": "have a GPS fix off the map (a wrong --osm or --origin?)",
    "searching": "were searching the map, not localized (/rho/state)",
    "unsettled": "were tracked by a filter still wider than search.settled_sd_m (searching)",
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
