"""One sequence, frame by frame: tiles, volumes, the filter, and the smoother at the end.

Per frame (``SequentialEstimator.step``):

1. **Sensors** (``rho_track.pipeline.sensors``): the usable GPS fix (each used once), the
   odometry increment, the time step; without odometry the speed and course of the
   accepted fixes (``filters.gps_motion``) and ``likelihood_temperature_no_odometry``.
2. **Prediction and gate.** A fresh fix whose normalized innovation against the
   prediction (``filters.gps_nis``) exceeds ``gps_gate_chi2`` (chi-square, 2 dof, 0.999)
   touches neither the filter nor the smoother (``gps_gated``).
3. **Tiles** (``rho_track.pipeline.tiles``). The filter's tile is centred on the
   prediction and sized by its uncertainty, plus a border band that is cropped from its
   volume (the model's scores fall off within about its BEV depth of the tile border).
   Before the filter starts it is the GPS tile (without GPS, the search below). The
   per-frame tile is the model's tile size on the frame's own fix
   (the single-image protocol; without a fix, the filter's tile). The views are encoded
   once per frame; when both tiles are one the matching is shared. A tile off the map or
   without map data gives no volume: the filter only predicts.
4. **Update.** The filter weighs its particles by the volume tempered by 3
   (``likelihood_temperature``: consecutive frames err together; 3 was the best of 1 / 3 /
   5 on three held-out rendered sequences, filtered PR@5m 96.7 / 100 / 98.8), a fix that
   passed the gate by a weak robust GPS term; the GPS tile's volume, when it is another
   tile, provides half of the filter's recovery samples (``inject_from_gps_tile``) and,
   when the fix passed the gate, weighs the particles that lie on it but off the
   filter's tile.
5. **Relocalization** (``rho_track.pipeline.relocalize``): after ``relocalize.after``
   rejected fixes in a row a second filter on the GPS tile is tested against the first
   on the images; it replaces the first only if the images say the first is lost.
6. **Smoother record** (``rho_track.pipeline.smoothing``): the frame's modes, the fix,
   the motion, the filter's estimate as the initial guess.

Without GPS, with a fix off the map, or with ``search.always`` the frames go to the search
(``rho_track.pipeline.global_search``, state ``searching``: the whole map, ``search.area``
or near ``initial_xy``) until it localizes; the filter then starts on the mode it found
(``localized``). ``smooth()`` runs GTSAM batch smoothing over the records at the end.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from filters import (
    Estimate,
    LikelihoodConfig,
    ParticleFilter,
    ParticleFilterConfig,
    SmootherConfig,
    VolumeLikelihood,
    gps_nis,
)
from filters.gps_motion import GpsMotion, GpsMotionConfig
from filters.motion import SensorNoise
from filters.trackers import GridTrackerConfig, Tracker, make_tracker
from rho_track._logger import logger
from rho_track.config import check
from rho_track.geo import yaw_error
from rho_track.osm.map import OsmMap, Tile
from rho_track.pipeline.global_search import GlobalSearch, LockWatch, SearchConfig
from rho_track.pipeline.relocalize import RelocalizeConfig, Relocalizer
from rho_track.pipeline.sensors import FrameSensors, SensorReader
from rho_track.pipeline.smoothing import (
    FrameRecord,
    ModesConfig,
    Smoothed,
    frame_modes,
    restart,
    smooth_records,
)
from rho_track.pipeline.tiles import TileConfig, filter_tile, tile_at
from rho_track.pipeline.volumes import (
    EncodedFrame,
    VolumeMatcher,
    crop_volume,
    position_covariance,
    readout_pose,
)
from sequences.frame import Frame

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SequentialConfig:
    """Everything ``localize`` tracks with (``--set tracking.<key>=...``): tiles,
    tempering, the GPS gate, and the nested configs of the sensor noise, the filters, the
    smoother and its inputs, relocalization and the GPS motion hints."""

    tiles: TileConfig = field(default_factory=TileConfig)  # rho_track.pipeline.tiles
    initial_xy: tuple[float, float] | None = None  # without GPS: search near it (ENU m)
    use_gps: bool = True  # False: ignore the log's GPS (--gps off)
    likelihood_temperature: float = 3.0  # extra tempering of the filter's likelihood (4.)
    likelihood_temperature_no_odometry: float = 2.0  # on frames without odometry
    gps_gate_chi2: float = 13.8  # NIS gate of a fix against the prediction (chi2, 2 dof)
    inject_from_gps_tile: bool = True  # half the filter's recovery samples from the GPS tile
    smooth_gps: bool = True  # GPS factors in the smoother (the fixes the gate passed)
    noise: SensorNoise = field(default_factory=SensorNoise)  # the filters' and smoother's
    filter: ParticleFilterConfig = field(default_factory=ParticleFilterConfig)  # particle
    grid: GridTrackerConfig = field(default_factory=GridTrackerConfig)  # --filter grid
    smoother: SmootherConfig = field(default_factory=SmootherConfig)  # GTSAM
    modes: ModesConfig = field(default_factory=ModesConfig)  # the smoother's measurements
    relocalize: RelocalizeConfig = field(default_factory=RelocalizeConfig)
    gps_motion: GpsMotionConfig = field(default_factory=GpsMotionConfig)  # no odometry
    search: SearchConfig = field(default_factory=SearchConfig)  # no GPS (or always)

    def __post_init__(self) -> None:
        check(
            self,
            positive=("likelihood_temperature", "likelihood_temperature_no_odometry",
                      "gps_gate_chi2"),
        )  # fmt: skip

    def tracker(self, kind: str, rng: np.random.Generator) -> Tracker:
        """A new ``particle`` or ``grid`` filter with this config's settings."""
        return make_tracker(kind, rng, self.noise, self.filter, self.grid)


@dataclass
class _Volumes:
    """One frame's tiles, volumes and likelihoods: the filter's (``f_``) and the
    per-frame one (``pf_``, on the GPS fix; the filter's when there is no fix)."""

    pf_tile: Tile | None = None
    f_tile: Tile | None = None
    f_vol: F32 | None = None
    lik: VolumeLikelihood | None = None
    pf_vol: F32 | None = None
    pf_lik: VolumeLikelihood | None = None


@dataclass
class FrameResult:
    """What one frame produced (None where it produced nothing)."""

    per_frame: F64 | None = None  # [3] pose
    per_frame_cov: F64 | None = None  # [2 x 2] position
    filtered: Estimate | None = None
    volume: F32 | None = None  # the filter tile's volume (for /rho/likelihood)
    tile: Tile | None = None
    state: str | None = None  # searching | localized (None: no filter)


@dataclass
class SequentialEstimator:
    osm: OsmMap
    matcher: VolumeMatcher
    tracker: Tracker | None  # None: per_frame only
    config: SequentialConfig = field(default_factory=SequentialConfig)
    spawn: Callable[[], Tracker] | None = None  # a fresh tracker, for the GPS hypothesis
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    smooth_records: bool = True  # keep the smoother's inputs (False: no smoothing)
    searcher: Callable[[], GlobalSearch] | None = None  # the whole-map search, when needed
    search: GlobalSearch | None = None  # ... while it runs
    watch: LockWatch | None = None  # ... and after its lock, until the filter is lost
    lost_xy: F64 | None = None  # where a lost filter was: the next search favours it
    counts: Counter[str] = field(default_factory=Counter)
    timings: dict[str, float] = field(default_factory=lambda: defaultdict(float))  # s per stage
    records: list[FrameRecord] = field(default_factory=list)
    relocalizer: Relocalizer = field(init=False)
    sensors: SensorReader = field(init=False)
    _temperature: float = field(init=False)  # the current frame's likelihood temperature

    def __post_init__(self) -> None:
        c = self.config
        self.sensors = SensorReader(c.noise.gps_sigma_m, c.use_gps, GpsMotion(c.gps_motion))
        self.relocalizer = Relocalizer(self.config.relocalize)
        self._temperature = self.config.likelihood_temperature

    # not in a checkpoint: the map, the model, the settings, the factories (their owners')
    _NOT_STATE = ("osm", "matcher", "config", "spawn", "smooth_records", "searcher")

    def state(self) -> dict[str, Any]:
        """Everything the next frames depend on (the filter with its random streams, the
        GPS hypothesis, the smoother's records, counts, timings), for a checkpoint: write it
        (``rho_track.pipeline.resume``) before the next ``step``."""
        return {
            f.name: getattr(self, f.name) for f in fields(self) if f.name not in self._NOT_STATE
        }

    def restore(self, state: dict[str, Any]) -> None:
        """The state of ``state()``, continued from (a resumed log)."""
        self.__dict__.update(state)

    @property
    def per_frame_half_m(self) -> float:
        h = self.config.tiles.per_frame_half_size_m
        return float(h if h is not None else self.matcher.cfg.tile_half_size_m)

    def _tile_around(self, est: Estimate) -> Tile | None:
        return filter_tile(self.osm, self.config.tiles, est, self.per_frame_half_m, self.rng)

    def _likelihood(
        self, enc: EncodedFrame, tile: Tile, crop: bool = False
    ) -> tuple[F32, VolumeLikelihood, Tile]:
        """The volume on ``tile`` as a likelihood; ``crop``: a filter tile, whose border band
        (``tiles.margin_m``) is cut from the volume (the returned tile is the cropped
        one)."""
        vol, log_ev = self.matcher.scored_volume(enc, tile)
        px = round(self.config.tiles.crop_m / tile.grid.resolution) if crop else 0
        if px > 0 and min(vol.shape[1:]) > 2 * px:
            vol, log_ev, tile = crop_volume(vol, log_ev, tile, px)
        lcfg = LikelihoodConfig(temperature=self._temperature)
        return vol, VolumeLikelihood(vol, tile.grid, lcfg, log_ev), tile

    # ------------------------------------------------------------ one frame

    def step(self, frame: Frame) -> FrameResult:
        """One frame: sensors, prediction and GPS gate, tiles (``inputs_s``); the view
        encoding (``encode_s``); the filter's and the per-frame volumes
        (``match_filter_s``, ``match_per_frame_s``); the filter update and the GPS
        hypothesis (``filter_s``); the smoother's record (``modes_s``)."""
        with self._timed("inputs_s"):
            inp = self.sensors.read(frame, self.counts)
            c = self.config
            self._temperature = (
                c.likelihood_temperature if inp.has_odometry
                else c.likelihood_temperature_no_odometry
            )  # fmt: skip
            prediction, use_gps = self._predict_and_gate(inp)
            tr = self.tracker
            idle = self.searcher is not None and tr is not None and not tr.initialized
            if idle and (inp.gps is None or c.search.always):
                return self._search(frame, inp)
            pf_tile, f_tile = self._tiles(inp, prediction)
            if idle:
                if pf_tile is None:  # a fix off the map (a wrong origin): search too
                    return self._search(frame, inp)
                self.search = None  # a fix on the map starts the filter instead
        with self._timed("encode_s"):
            enc: EncodedFrame | None = None
            if pf_tile is not None or f_tile is not None:
                enc = self.matcher.encode(frame)
                if enc is None:
                    self.counts["pinhole_without_calibration"] += 1
        out = FrameResult()
        vols = _Volumes(pf_tile=pf_tile, f_tile=f_tile)
        with self._timed("match_filter_s"):
            if enc is not None and f_tile is not None:
                vols.f_vol, vols.lik, vols.f_tile = self._likelihood(
                    enc, f_tile, crop=f_tile is not pf_tile
                )
        with self._timed("match_per_frame_s"):
            self._per_frame_volume(enc, vols, out)
        with self._timed("filter_s"):
            self._filter(enc, inp, prediction, use_gps, vols, out)
        with self._timed("modes_s"):
            self._record(inp, use_gps, vols, out)
        self.counts["frames"] += 1
        self.counts["with_volume"] += vols.pf_vol is not None  # set whenever any volume is
        self.counts["per_frame"] += out.per_frame is not None
        self.counts["filtered"] += out.filtered is not None
        if out.filtered is not None:
            out.state = "localized" if self.watch is None else self._settled(out.filtered)
        return out

    def _settled(self, est: Estimate) -> str:
        """The state of a frame tracked by the filter a lock started: ``localized`` while
        its position spread is within ``SearchConfig.settled_sd_m`` (0: always), else
        ``searching`` (counted ``unsettled``)."""
        bound = self.config.search.settled_sd_m
        if bound <= 0.0 or float(np.sqrt(np.trace(est.covariance[:2, :2]))) <= bound:
            return "localized"
        self.counts["unsettled"] += 1
        return "searching"

    def _search(self, frame: Frame, inp: FrameSensors) -> FrameResult:
        """A frame of the whole-map search; when it localizes, the filter starts there."""
        assert self.tracker is not None and self.searcher is not None
        if self.search is None:
            self.search = self.searcher()
            if self.lost_xy is not None:
                c = self.search.config
                self.search.favour(self.lost_xy, c.relock_radius_m, c.relock_share)
                self.lost_xy = None
        with self._timed("search_s"):  # the view encoding included
            enc = self.matcher.encode(frame)
            t = self.matcher.temperature_of(enc) if enc is not None else None
            est: Estimate = self.search.step(enc, inp.delta, inp.dt, t, inp.unscaled)
        out = FrameResult(filtered=est, state="searching")
        self.counts.update(frames=1, filtered=1, with_volume=int(enc is not None))
        modes, initial = [], None
        if self.search.localized and enc is not None:
            x, y, half = float(est.pose[0]), float(est.pose[1]), self.per_frame_half_m
            tile = tile_at(self.osm, self.config.tiles, x, y, half)
            lik = self._likelihood(enc, tile)[1] if tile is not None else None
            if self.search.config.start_from_mode_poses:
                poses = self.search.mode_poses(self.config.filter.num_particles, self.rng)
                self.tracker.initialize(lik, None, None, self.search.config.speed_mps, poses)
            else:  # the mode as a GPS-like prior mixed with the tile's volume (weighed by
                # the mode's heading, half the speeds about the search's own: options)
                sc = self.search.config
                speed = sc.speed_mps if sc.start_speed_hint else None
                heading = None
                if sc.heading_uniform_share < 1.0:
                    heading = self.search.mode_heading(sc.heading_uniform_share)
                self.tracker.initialize(lik, est.pose[:2], est.covariance[:2, :2], speed,
                                        heading_prior=heading)  # fmt: skip
            self._cap_injection(self.config.search.inject_max_after_lock)
            first = self.tracker.update(lik, None, None)
            if self._handed_off(est, first):
                out.filtered, initial = first, first.pose
                self.counts["localized_at_frame"] = self.counts["frames"] - 1
                self.search, self.watch = None, LockWatch(self.config.search)
                out.state = self._settled(first)
                if self.smooth_records:
                    modes = frame_modes(self.config.modes, lik, None, first)
            else:  # the search goes on, and tries again at the next frame
                self.counts["handoff_rejected"] += 1
        self.counts["searching"] += out.state == "searching"
        self.records.append(FrameRecord(inp.t, inp.delta, None, modes, None, initial))
        return out

    def _handed_off(self, mode: Estimate, first: Estimate) -> bool:
        """Whether the filter that the search's lock started agrees with the mode it
        started from (``SearchConfig.handoff_check``): its first estimate within
        ``lock_radius_m`` and ``handoff_yaw_deg`` of it. If not, the filter is replaced
        by a fresh one (it has not started) and the frame stays ``searching``."""
        c = self.config.search
        if not c.handoff_check or self.spawn is None:
            return True
        d = float(np.hypot(*(first.pose[:2] - mode.pose[:2])))
        if (
            d <= c.lock_radius_m
            and float(yaw_error(first.pose[2], mode.pose[2])) <= c.handoff_yaw_deg
        ):
            return True
        self.tracker = self.spawn()
        return False

    def _cap_injection(self, cap: float | None) -> None:
        """The locked particle filter's share of volume samples per frame at most ``cap``
        (``SearchConfig.inject_max_after_lock``; the grid tracker injects none)."""
        tr = self.tracker
        if cap is None or not isinstance(tr, ParticleFilter):
            return
        c = tr.config
        tr.config = replace(c, inject_max=min(c.inject_max, cap),
                            inject_fraction=min(c.inject_fraction, cap))  # fmt: skip

    @contextmanager
    def _timed(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[stage] += time.perf_counter() - t0

    def _predict_and_gate(
        self, inp: FrameSensors
    ) -> tuple[Estimate | None, tuple[F64, F64] | None]:
        """The filter's prediction, and the fresh fix if the gate lets it through: a fix
        that the prediction cannot explain does not touch the filter."""
        tr = self.tracker
        prediction = None
        if tr is not None and tr.initialized:
            prediction = tr.predict(inp.delta, inp.dt, inp.speed, inp.course, inp.unscaled)
        use_gps = inp.fresh_gps
        if prediction is not None and inp.fresh_gps is not None:
            passed = gps_nis(prediction, *inp.fresh_gps) <= self.config.gps_gate_chi2
            self.relocalizer.gate(passed, inp.fresh_gps, prediction)
            if not passed:
                use_gps = None
                self.counts["gps_gated"] += 1
        if use_gps is not None:
            self.sensors.accept(inp, use_gps)
        return prediction, use_gps

    def _tiles(
        self, inp: FrameSensors, prediction: Estimate | None
    ) -> tuple[Tile | None, Tile | None]:
        """The per-frame tile (on the fix) and the filter's tile (around the prediction;
        before the filter starts, the per-frame tile or a search tile)."""
        c, gps, tr = self.config, inp.gps, self.tracker
        pf_tile = None
        if gps is not None:
            pf_tile = tile_at(self.osm, c.tiles, gps[0][0], gps[0][1], self.per_frame_half_m)
            self.counts["gps_off_map"] += pf_tile is None
        f_tile = None
        if tr is not None:
            if prediction is not None:
                f_tile = self._tile_around(prediction)
                self.counts["filter_off_map"] += f_tile is None
            elif pf_tile is not None:
                f_tile = pf_tile
            else:
                prior = c.initial_xy if gps is None else gps[0]
                if prior is None:
                    prior = (0.0, 0.0)
                    if not self.counts["search_at_origin"]:
                        logger.warning("no GPS fix and no initial position: searching around "
                                       "the log's ENU origin")  # fmt: skip
                    self.counts["search_at_origin"] += 1
                half = c.tiles.search_half_size_m
                f_tile = tile_at(self.osm, c.tiles, float(prior[0]), float(prior[1]), half)
        if pf_tile is None and f_tile is None:
            wanted = gps is not None or tr is not None
            self.counts["off_map" if wanted else "no_gps_no_filter"] += 1
        return pf_tile, f_tile

    def _per_frame_volume(self, enc: EncodedFrame | None, v: _Volumes, out: FrameResult) -> None:
        """The per-frame volume (the filter's when both tiles are one) and its pose."""
        if enc is not None and v.pf_tile is not None:
            if v.pf_tile is v.f_tile:
                v.pf_vol, v.pf_lik = v.f_vol, v.lik
            else:
                v.pf_vol, v.pf_lik, _ = self._likelihood(enc, v.pf_tile)
        elif v.f_vol is not None:
            v.pf_vol, v.pf_tile, v.pf_lik = v.f_vol, v.f_tile, v.lik
        if v.pf_vol is not None and v.pf_tile is not None:
            out.per_frame = readout_pose(v.pf_vol, v.pf_tile.grid)
            out.per_frame_cov = position_covariance(v.pf_vol, v.pf_tile.grid, out.per_frame[:2])

    def _filter(
        self, enc: EncodedFrame | None, inp: FrameSensors, prediction: Estimate | None,
        use_gps: tuple[F64, F64] | None, v: _Volumes, out: FrameResult,
    ) -> None:  # fmt: skip
        """Initialize or update the tracker, then the GPS hypothesis test (5.)."""
        tr, gps = self.tracker, inp.gps
        g_xy, g_cov = use_gps if use_gps is not None else (None, None)
        if tr is not None:
            if not tr.initialized and (v.lik is not None or gps is not None):
                tr.initialize(v.lik, gps[0] if gps else None, gps[1] if gps else None)
                g_xy, g_cov = gps if gps is not None else (None, None)
            if tr.initialized:
                other = (
                    v.pf_lik if v.pf_lik is not v.lik and self.config.inject_from_gps_tile else None
                )
                out.filtered = tr.update(v.lik, g_xy, g_cov, other)
                if g_xy is not None and tr.log_ml is not None:  # the GPS agreed with it
                    self.relocalizer.agreed(tr.log_ml, tr.odometry_scale_belief())
                if self.watch is not None and self.spawn and self._lost(enc, v, prediction, out):
                    self.tracker, self.watch = self.spawn(), None  # search again
                    self.lost_xy = out.filtered.pose[:2].copy()
                    self.counts["lost_lock"] += 1
            elif prediction is not None:
                out.filtered = prediction
            out.filtered = self._relocalize(enc, inp, v.pf_lik, out.filtered)
        out.volume, out.tile = v.f_vol, v.f_tile

    def _lost(
        self, enc: EncodedFrame | None, v: _Volumes, prediction: Estimate | None,
        out: FrameResult,
    ) -> bool:  # fmt: skip
        """Whether the filter that the search started has lost its camera (``LockWatch``):
        its evidence fell, or its tile has been off the map for frames on end. A fall is
        forgiven (``search.lost_veto_m``) where the frame's per-frame pose lies within that
        distance of the filter's prediction (the odometry's, before this frame): the
        camera is where the filter expects it and its particles lag (a sharp turn the
        odometry missed), which its volume samples correct; a camera carried elsewhere
        leaves the volume's peak anywhere on the tile."""
        assert self.watch is not None and self.tracker is not None
        log_ml = self.tracker.log_ml
        if log_ml is None:
            return v.f_tile is None and self.watch.off_map()
        k = self.matcher.evidence_scale(enc) if enc is not None else 1.0
        if not self.watch.lost(log_ml, k, self._temperature):
            return False
        r = self.config.search.lost_veto_m
        if r > 0 and prediction is not None and out.per_frame is not None:
            if np.hypot(*(out.per_frame[:2] - prediction.pose[:2])) <= r:
                self.watch.forgive()
                self.counts["lost_vetoed"] += 1
                return False
        return True

    def _relocalize(
        self,
        enc: EncodedFrame | None,
        inp: FrameSensors,
        gps_lik: VolumeLikelihood | None,
        est: Estimate | None,
    ) -> Estimate | None:
        """The GPS hypothesis's frame (``rho_track.pipeline.relocalize``); when it wins it
        becomes the filter and the smoother's records restart from its estimates."""
        tr = self.tracker
        if tr is None or self.spawn is None:
            return est

        def around(pred: Estimate) -> VolumeLikelihood | None:
            assert enc is not None
            tile = self._tile_around(pred)
            return self._likelihood(enc, tile, crop=True)[1] if tile is not None else None

        scale = self.matcher.evidence_scale(enc) if enc is not None else 1.0
        switch = self.relocalizer.step(
            tr, self.spawn, len(self.records), enc is not None, inp.fresh_gps, gps_lik,
            (inp.delta, inp.dt, inp.speed), around, scale, self.counts,
        )  # fmt: skip
        if switch is None:
            return est
        self.tracker = switch.tracker
        restart(self.records, switch.start, switch.poses)
        logger.warning("relocalized on the GPS tile (image evidence %+.1f nats over %d frames)",
                       switch.lead_nats, switch.frames)  # fmt: skip
        fix = inp.fresh_gps
        return switch.tracker.update(None, fix[0], fix[1]) if fix is not None else est

    def _record(
        self, inp: FrameSensors, use_gps: tuple[F64, F64] | None, v: _Volumes, out: FrameResult
    ) -> None:
        """The smoother's inputs of this frame (``rho_track.pipeline.smoothing``)."""
        c = self.config
        modes = []
        if self.smooth_records:
            # the GPS tile's modes only where the fix disagrees with the filter (it may be
            # lost); elsewhere they add nothing but that tile's centre pull toward the fix
            gated = inp.fresh_gps is not None and use_gps is None
            lik = v.lik if v.lik is not None else v.pf_lik
            modes = frame_modes(c.modes, lik, v.pf_lik if gated else None, out.filtered)
        motion = None
        tr = self.tracker  # the GPS hypothesis may have replaced it
        if inp.delta is None and tr is not None and tr.initialized and inp.dt is not None:
            motion = tr.velocity_increment(inp.dt)
        initial = out.filtered.pose if out.filtered is not None else out.per_frame
        gps = use_gps if c.smooth_gps else None
        self.records.append(
            FrameRecord(inp.t, inp.delta, motion, modes, gps, initial, out.per_frame)
        )

    # ------------------------------------------------------------ smoothing

    def odometry_scale(self) -> float:
        """The filter's final estimate of the odometry's scale factor (the smoother starts
        its own from it, ``SmootherConfig.odometry_scale``)."""
        return self.tracker.odometry_scale() if self.tracker is not None else 1.0

    def smooth(self) -> Smoothed | None:
        """Batch smoothing (``smoothing.smooth_records``) from the first frame with an
        estimate on, or None (nothing to smooth)."""
        t0 = time.perf_counter()
        out = smooth_records(self.records, self.config.smoother, self.config.noise,
                             self.odometry_scale())  # fmt: skip
        if out is not None:
            self.timings["smooth_s"] += time.perf_counter() - t0
            self.counts["smoothed"] = len(out.timestamps_ns)
        return out
