"""One sequence, frame by frame: tiles, volumes, the filter, and the smoother at the end.

Per frame (``SequentialEstimator.step``):

1. GPS: a fix is used when it is finite with a usable covariance (else the configured
   default sigma); a fix already used by the previous frame (GPS slower than the camera)
   is not applied to the filter twice. Gate: a fresh fix whose normalized innovation
   against the prediction (``filters.particle.gps_nis``: prediction covariance plus the
   fix's) exceeds ``gps_gate_chi2`` (chi-square, 2 dof, 0.999) does not touch the filter
   and is not given to the smoother (counted ``gps_gated``).
2. Motion: the odometry increment ``between(odom[i-1], odom[i])``; without it, the
   filter's constant-velocity model over the frame interval (``filters.motion.
   VelocityNoise``, speeds seeded from the displacement of consecutive fixes), and for the
   smoother the filter's mean velocity over the interval (``_Record.motion``).
3. Filter tile: around the filter's prediction (``filters.particle.prediction_estimate``:
   its dominant mode, or all particles' mean and covariance when that mode holds less than
   half the weight, as after a step without odometry or speed; the GPS gate of 1. tests
   against the same), half-size from its uncertainty
   (``filters.suggest_tile``) plus ``tile_jitter_m``, rounded up to ``tile_step_m``
   (``adaptive_tile=False`` keeps the model's tile size), its centre moved by a seeded
   uniform offset of up to ``tile_jitter_m`` per axis (7.). Before the filter starts: the
   GPS tile, or without GPS a search tile of ``search_half_size_m`` around the prior.
4. per_frame tile: the model's tile size on the frame's own GPS fix (the single-image
   protocol); without GPS (or with a fix off the map), the filter's tile. When both tiles
   coincide the matching is shared; the views are encoded once per frame either way.
5. A tile whose centre is off the map, or that holds no map data, gives no volume: the
   frame is counted, the filter only predicts (and takes the GPS fix).
6. The filter updates with the volume (and the weak robust GPS term when the gate passed
   the fix); the smoother's measurement is the filter volume's top modes, its peak near
   the filter's estimate (within 3 sigma, 2-8 m and 10-45 deg: the local evidence the
   filter followed, which a weak volume's global top modes miss; on the Helsinki night
   case of bench_faults smoothed PR@5m 42.5 without it, 91.7 with it), plus, on frames
   whose fix failed the gate (the filter may be lost), the GPS tile's, their weights on
   one scale (the volumes' log-evidence), so a lost filter does not leave the smoother
   with only its own modes. (On every frame, the GPS tile's modes made the smoothed track
   worse: on the 16-frame test sequence, smoothed errors 7.5 -> 3.5 m instead of 3.9 ->
   0.9 m, since that tile's centre pull drags its modes toward the biased fix.) The
   smoother takes odometry at the final filter's estimate of its scale factor (Helsinki
   odom_scale case, +10 %: smoothed PR@1m 17.5 -> 49.2). Max-mixture's null hypothesis
   (``smoother_null_mode``, ``_null_mode``: the filter volume's mass outside its modes,
   as wide as the tile) is off by default: it keeps a flat volume's random modes from
   pulling the smoother where the odometry carries the track, and loses the filter's
   local evidence where it does not. Smoothing the same filter records (smoothed PR@1m /
   PR@5m / OR@5deg without -> with it): the 16-frame test sequence 0 / 56.2 / 18.8 ->
   0 / 100 / 100; bench_faults Helsinki clean 45.0 / 100 / 97.5 -> 70.0 / 100 / 100,
   Helsinki night 38.3 / 87.5 / 92.5 -> 12.5 / 48.3 / 90.0, bavaria_small clean 59.2 /
   100 / 100 -> 53.3 / 100 / 100, bavaria_small no_odom 16.7 / 73.3 / 41.7 -> 9.2 / 43.3
   / 32.5. A fixed small null weight (0.1-0.001 of the top mode) changed nothing. The
   mode summary itself is the limit on weak volumes.
7. Tile-centre bias (see 10. for its cause): the shipped model prefers poses near the
   tile centre (measured on held-out frames: with the tile centred 4 m behind the camera
   the tempered likelihood preferred the point 4 m behind over the truth in 72 % of
   frames; centred 10 m to the side, 38 %; centred on the truth, 27 %). A tile centred on
   the filter's prediction therefore confirms the prediction, and a track that fell
   behind (odometry scale error, a GPS-biased start) stayed behind: the "one-frame lag"
   of short sequences. The per-particle odometry scale (``filters.particle``) removes the
   drift that fed it; ``tile_jitter_m`` (a seeded uniform offset of the filter tile's
   centre, the first remedy, default 0 now) makes the pull random instead of removing it.
8. Relocalization by image evidence: the filter's tiles follow its own prediction, so a
   lost filter (kidnapped, a wrong lock) sees no volume of the true place. When
   ``relocalize_after`` fresh fixes in a row fail the gate, a second filter starts from the
   GPS tile's volume and the fix and runs beside the first on its own tiles. A sequential
   test on the difference of their summed log marginal likelihoods (on the volumes'
   unnormalized scores, comparable between tiles to about a nat: one pose scored 8.6-10.0
   tempered nats on tiles of half-size 24-64 m, epoch 14) decides: from ``relocalize_min_frames``
   on, the second replaces the first once it leads by ``relocalize_margin_nats``, and is
   dropped once it trails by ``relocalize_reject_nats``; after ``relocalize_frames`` the
   first is kept. The second must also find the first filter lost: the first's mean
   log marginal likelihood over the test must lie ``relocalize_fit_drop_nats`` below its
   level (median) on its last ``relocalize_fit_window`` frames whose fix passed the gate;
   a filter that explains its images as well as while the GPS agreed is not lost, the GPS
   is. (A stronger model finds look-alike streets: on the 16-frame Helsinki test walk with
   the fixes moved 100 m east, tiny_v3 epoch 14 scored the street there 1-2 nats per frame
   above the camera's own, so the margin alone relocalized the filter onto it, 101-109 m
   off; the kept filter's level moved < 1 nat. On bench_faults' Helsinki kidnapping the
   lost filter's level fell 7 nats, 17.5 -> 3.7-10.8.) And the second must have found a
   place: its mean log marginal likelihood over the test must lie
   ``relocalize_min_contrast_nats`` above a uniform guess over its own tiles. The
   unnormalized scores' overall level differs between places by several nats (on
   bench_faults' bavaria_small jump, epoch 17: a uniform guess scored 12.9-14.2 on the
   jumped tiles, 8.2-10.1 on the camera's), so a featureless tile can lead a filter that
   follows a real but weak peak: there the hypothesis explained its tiles 0.2-0.3 nats per
   frame better than uniform and won by 4 nats while the kept filter (0-1 m off, its fit
   fallen from 20 to 11 over 30 gated frames) explained its own 2.5-2.8 better; the filter
   went 104 m toward the jump. A kidnapped filter's hypothesis explains its tile 7-8 nats
   better than uniform (Helsinki). On pinhole frames every threshold of this rule is
   scaled by ``VolumeMatcher.evidence_scale`` (the panorama temperature over the pinhole
   one): their tempered log-likelihoods differ by that much less. A first filter whose tile is off
   the map has no image evidence; it is
   credited a uniform guess over the second's tile (``VolumeLikelihood.uniform_log_ml``),
   so a filter that drove off the map loses. A faulty GPS never moves the filter: its
   hypothesis loses on the images (bench_faults gps_jump: the wrong hypotheses trailed by
   3-5 nats after one frame and 5-10 after two), and the gate keeps its fixes out. On the
   bavaria_small kidnapping (the lost filter off the map) this took the filter back
   within 5 m in 9 frames; before (a fixed 6-frame test, no credit for a filter off the
   map) it never came back.
9. Likelihood tempering: the filter uses ``log_softmax(volume / 3)``. A calibrated volume is
   right for one frame, but consecutive frames err together (same street, same map gaps),
   so multiplying them as independent evidence is overconfident. Measured on held-out
   sequences 101-103 (80 frames each, not the demo's), the final training export before its
   calibration (T = 1), filtered PR@5m / OR@5deg / ATE: T=1 96.7 / 98.8 / 2.0 m, T=3
   100 / 99.2 / 1.7 m, T=5 98.8 / 97.1 / 2.3 m; with the preliminary epoch-2 checkpoint the
   filter lost track at T=1 (ATE 77 m without relocalization, 17.5 m with it) but not at
   T=3 (2.1 m). Revisited with this file's changes (shipped checkpoint, the 30-frame
   Helsinki walk ``synth --seed 0``): T=1 filtered PR@5m 13.3 (the filter locks onto
   wrong peaks), T=3 70.0; T stays 3.

10. The border band, the cause of 7.: the model's scores fall off within ~16 m of the
   tile border, where its BEV (16 m deep) reaches past the tile. Measured by fitting the
   prior that makes the mean position marginal flat (EM prior correction) over held-out
   frames placed uniformly on the tile: for 64 m tiles flat to 16 m from the centre,
   then 6 nats lower at the border; for 96 m tiles flat to ~30 m, the same 6 nats at the
   border: a function of the distance to the border, not to the centre. Filter tiles are
   therefore ``tile_margin_m`` larger than the region the filter needs and their volumes
   cropped by it (``_crop``: renormalized, log-evidence moved so the unnormalized score
   of each pose is kept); the per-frame tile keeps the single-image protocol (there the
   band acts as the model's GPS prior, as in training).
11. The GPS course without odometry. On a straight street the volume explains a heading
   and its reverse almost equally (the street looks the same both ways), and the velocity
   model moves each particle forward along its heading: a filter that flips its heading
   walks away from the camera at the camera's speed, gates out the GPS and is lost
   (measured on the Helsinki no-odometry walk, frames 81-112: 180 deg off, up to 160 m
   away). Without odometry the direction of the accepted fixes' displacement over the
   speed window is therefore a soft heading measurement (``filters.gps_motion``,
   ``filters.course_log_likelihood``: a wrapped Gaussian of at least 15 deg with a 5 %
   uniform share), used only where it is a heading: the window spans >= 10 m, its two
   halves agree within 30 deg (no turn), its newest fix is <= 10 s old.

``smooth()`` runs GTSAM batch smoothing (``filters.smooth_batch``) over the frames from
the first estimate on, initialized from the filter (per_frame, then dead reckoning, where
it has no estimate). Memory per frame kept for it: a few modes and a GPS fix.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from filters import (
    Estimate,
    LikelihoodConfig,
    VolumeLikelihood,
    VolumeMode,
    smooth_batch,
    suggest_tile,
)
from filters.factor_graph import SmootherConfig, smoother_config
from filters.gps_motion import GpsMotion, GpsMotionConfig
from filters.likelihood import logsumexp
from filters.motion import SensorNoise
from filters.particle import gps_nis
from filters.trackers import Tracker
from rho_track._logger import logger
from rho_track.errors import TileError
from rho_track.geo import between, compose
from rho_track.osm.map import OsmMap, Tile
from rho_track.pipeline.volumes import (
    EncodedFrame,
    VolumeMatcher,
    position_covariance,
    readout_pose,
)
from sequences.frame import Frame

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SequentialConfig:
    per_frame_half_size_m: float | None = None  # None: the checkpoint's tile half-size
    adaptive_tile: bool = True  # filter tile sized by its uncertainty
    min_half_size_m: float = 8.0  # of the filter's region, before the margin
    max_half_size_m: float = 64.0
    tile_step_m: float = 8.0  # filter tile half-sizes are multiples of this
    tile_jitter_m: float = 0.0  # filter tile centre: prediction + U(-j, j) per axis (7.)
    tile_margin_m: float = 16.0  # border band cropped from filter volumes (10.; BEV reach)
    search_half_size_m: float = 64.0  # the first tiles without GPS
    noise: SensorNoise = field(default_factory=SensorNoise)  # the filter's and smoother's
    initial_xy: tuple[float, float] | None = None  # prior position without GPS (ENU m)
    num_modes: int = 3  # smoother measurement components per frame (filter tile)
    num_gps_tile_modes: int = 2  # more from the GPS tile when it is another tile
    num_local_modes: int = 1  # and the filter tile's peak near the filter's estimate (6.)
    smoother_null_mode: bool = False  # and max-mixture's null hypothesis (6.; measured)
    smooth: bool = True
    smooth_gps: bool = True  # GPS factors in the smoother (the fixes the gate passed)
    likelihood_temperature: float = 3.0  # extra tempering of the filter's likelihood (9.)
    likelihood_temperature_no_odometry: float = 2.0  # on frames without odometry (9.)
    smoother_temperature: float = 3.0  # of the volumes the smoother's modes come from
    gps_gate_chi2: float = 13.8  # NIS gate of a fix against the prediction (chi2, 2 dof, 0.999)
    relocalize_after: int = 3  # gated-out fixes in a row before the GPS hypothesis is tried
    relocalize_min_frames: int = 2  # the sequential test decides after this many frames ...
    relocalize_frames: int = 8  # ... and gives up (keeps the filter) after this many
    relocalize_margin_nats: float = 3.0  # the GPS hypothesis wins by this much (0: never)
    relocalize_reject_nats: float = 6.0  # ... and loses early below minus this much
    # ... and only if the first filter explains its images this much worse (mean log
    # marginal likelihood over the test) than on its last frames the GPS agreed with (8.)
    relocalize_fit_drop_nats: float = 4.0  # 0: off (the margin alone decides)
    relocalize_fit_window: int = 10  # agreeing frames the first filter's level is taken over
    # ... and only if the second explains its images this much better per frame than a
    # uniform guess over its own tiles (8.): a brighter tile without a peak is no evidence
    relocalize_min_contrast_nats: float = 1.0  # 0: off
    # without odometry: speed and course from the accepted fixes (11.)
    gps_motion: GpsMotionConfig = field(default_factory=GpsMotionConfig)
    inject_from_gps_tile: bool = True  # half the filter's recovery samples from the GPS tile


@dataclass
class FrameResult:
    """What one frame produced (None where it produced nothing)."""

    per_frame: F64 | None = None  # [3] pose
    per_frame_cov: F64 | None = None  # [2 x 2] position
    filtered: Estimate | None = None
    volume: F32 | None = None  # the filter tile's volume (for /rho/likelihood)
    tile: Tile | None = None


@dataclass
class _Record:
    """Per-frame inputs of the smoother."""

    timestamp_ns: int
    delta: F64 | None  # odometry from the previous frame
    motion: F64 | None  # without odometry: the filter's velocity over the same interval
    modes: list[VolumeMode]
    gps: tuple[F64, F64] | None
    initial: F64 | None
    per_frame: F64 | None = None
    break_before: bool = False  # the filter was relocalized: no motion link into this frame


@dataclass(frozen=True)
class _Inputs:
    """One frame's sensors, as ``step`` uses them."""

    t: int  # timestamp, ns
    gps: tuple[F64, F64] | None  # the frame's fix (xy, cov), if usable
    fresh_gps: tuple[F64, F64] | None  # ... and not one an earlier frame already used
    delta: F64 | None  # odometry increment from the previous frame
    dt: float | None  # s since the previous frame
    speed: tuple[float, float] | None  # without odometry: GPS speed (m/s, sd)
    course: tuple[float, float] | None  # without odometry: GPS course (deg, sd)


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
class _Hypothesis:
    """A second filter started on the GPS tile while the fixes disagree with the first."""

    tracker: Tracker
    frames: int = 0
    log_ml: float = 0.0  # its summed log marginal likelihood
    main_log_ml: float = 0.0  # the main filter's over the same frames
    start: int = 0  # record index of the first rejected fix of the streak
    poses: dict[int, F64] = field(default_factory=dict)  # record index -> its estimate
    main_level: float | None = None  # the main filter's log_ml while the GPS agreed
    contrast: float = 0.0  # its log_ml above a uniform guess over its tiles, summed


@dataclass
class SequentialEstimator:
    osm: OsmMap
    matcher: VolumeMatcher
    tracker: Tracker | None  # None: per_frame only
    config: SequentialConfig = field(default_factory=SequentialConfig)
    spawn: Callable[[], Tracker] | None = None  # a fresh tracker, for the GPS hypothesis
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    counts: Counter[str] = field(default_factory=Counter)
    timings: dict[str, float] = field(default_factory=lambda: defaultdict(float))  # s per stage
    records: list[_Record] = field(default_factory=list)
    _prev_odom: F64 | None = None
    _prev_t: int | None = None
    _last_fix_t: int | None = None
    _gated: int = 0  # consecutive fresh fixes the gate rejected
    _hyp: _Hypothesis | None = None
    _fits: list[float] = field(default_factory=list)  # main log_ml on agreeing frames (8.)
    _gps_motion: GpsMotion = field(init=False)  # speed and course from accepted fixes
    _temperature: float = 3.0  # the current frame's likelihood temperature

    def __post_init__(self) -> None:
        self._gps_motion = GpsMotion(self.config.gps_motion)

    # what a checkpoint must not hold: the map, the model, the settings, the spawner (its
    # random stream is saved by its owner)
    _NOT_STATE = ("osm", "matcher", "config", "spawn")

    def state(self) -> dict[str, Any]:
        """Everything the next frames depend on (the filter with its random streams, the
        GPS hypothesis, the smoother's records, counts, timings), for a checkpoint: write it
        (``rho_track.pipeline.resume``) before the next ``step``."""
        return {
            f.name: getattr(self, f.name) for f in fields(self) if f.name not in self._NOT_STATE
        }

    def restore(self, state: dict[str, Any]) -> None:
        """The state of ``state()``, continued from (a resumed log)."""
        for k, v in state.items():
            setattr(self, k, v)

    # ------------------------------------------------------------ inputs

    def _gps(self, frame: Frame) -> tuple[F64, F64] | None:
        g = frame.gps
        if g is None:
            self.counts["no_gps"] += 1
            return None
        xy = np.asarray(g.xy, np.float64)
        if not np.all(np.isfinite(xy)):
            self.counts["nan_fix"] += 1
            return None
        cov = np.asarray(g.covariance_enu, np.float64)[:2, :2]
        ok = np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 1e-6)
        if not ok:
            self.counts["gps_without_covariance"] += 1
            cov = np.eye(2) * self.config.noise.gps_sigma_m**2
        return xy, cov

    def _delta(self, frame: Frame) -> F64 | None:
        odom = frame.odom
        d = None
        if odom is None or not np.all(np.isfinite(odom)):
            self.counts["no_odometry"] += 1
            odom = None
        elif self._prev_odom is not None:
            d = between(self._prev_odom, odom)
        self._prev_odom = odom
        return d

    def _tile(self, x: float, y: float, half: float) -> Tile | None:
        try:
            t = self.osm.tile(x, y, half)
        except TileError:
            return None
        return t if t.raster.any() else None

    @property
    def per_frame_half_m(self) -> float:
        h = self.config.per_frame_half_size_m
        return float(h if h is not None else self.matcher.cfg.tile_half_size_m)

    @property
    def _margin_m(self) -> float:
        c = self.config
        return c.tile_margin_m if c.adaptive_tile else 0.0

    def _half(self, est: Estimate) -> float:
        """The filter tile's half-size: the region the filter needs (its uncertainty, plus
        the jitter) and the border band that is cropped from its volume."""
        c = self.config
        if not c.adaptive_tile:
            return self.per_frame_half_m
        m = self._margin_m
        _, half = suggest_tile(
            est, min_half_size_m=c.min_half_size_m, max_half_size_m=c.max_half_size_m - m
        )
        half += c.tile_jitter_m + m
        return float(min(np.ceil(half / c.tile_step_m) * c.tile_step_m, c.max_half_size_m))

    def _tile_around(self, est: Estimate) -> Tile | None:
        """The filter's tile: around the prediction, its centre jittered (7. in the module
        docstring: the model favours the tile centre, so a tile centred on the prediction
        would make each volume confirm the prediction)."""
        j = self.config.tile_jitter_m
        off = self.rng.uniform(-j, j, 2) if j > 0 else np.zeros(2)
        return self._tile(est.pose[0] + off[0], est.pose[1] + off[1], self._half(est))

    def _likelihood(
        self, enc: EncodedFrame, tile: Tile, crop: bool = False
    ) -> tuple[F32, VolumeLikelihood, Tile]:
        """The volume on ``tile`` as a likelihood; ``crop``: a filter tile, whose border band
        (``tile_margin_m``, 10. in the module docstring) is cut from the volume (the
        returned tile is the cropped one)."""
        vol, log_ev = self.matcher.scored_volume(enc, tile)
        px = round(self._margin_m / tile.grid.resolution) if crop else 0
        if px > 0 and min(vol.shape[1:]) > 2 * px:
            vol, log_ev, tile = _crop(vol, log_ev, tile, px)
        lcfg = LikelihoodConfig(temperature=self._temperature)
        return vol, VolumeLikelihood(vol, tile.grid, lcfg, log_ev), tile

    # ------------------------------------------------------------ one frame

    def step(self, frame: Frame) -> FrameResult:
        """One frame: sensors, prediction and GPS gate, tiles (``inputs_s``); the view
        encoding (``encode_s``); the filter's and the per-frame volumes
        (``match_filter_s``, ``match_per_frame_s``); the filter update and the GPS
        hypothesis (``filter_s``); the smoother's record (``modes_s``)."""
        with self._timed("inputs_s"):
            inp = self._inputs(frame)
            prediction, use_gps = self._predict_and_gate(frame, inp)
            pf_tile, f_tile = self._tiles(inp, prediction)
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
        return out

    @contextmanager
    def _timed(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[stage] += time.perf_counter() - t0

    def _inputs(self, frame: Frame) -> _Inputs:
        """The frame's sensors: its GPS fix (and whether it is new), odometry increment,
        time step and, without odometry, the GPS speed and course."""
        c = self.config
        gps = self._gps(frame)
        delta = self._delta(frame)
        t = frame.timestamp_ns
        dt = (t - self._prev_t) * 1e-9 if self._prev_t is not None and t > self._prev_t else None
        self._prev_t = t
        has_odom = self._prev_odom is not None  # _delta kept this frame's usable odometry
        self._temperature = (
            c.likelihood_temperature if has_odom else c.likelihood_temperature_no_odometry
        )
        fresh_gps = gps if gps is not None and frame.gps is not None else None
        if fresh_gps is not None and frame.gps is not None:
            if self._last_fix_t == frame.gps.timestamp_ns:
                fresh_gps = None
                self.counts["gps_reused"] += 1
            self._last_fix_t = frame.gps.timestamp_ns
        speed = self._gps_motion.speed() if delta is None else None
        course = self._gps_motion.course(t, speed) if delta is None else None
        if course is not None:
            self.counts["gps_course"] += 1
        return _Inputs(t, gps, fresh_gps, delta, dt, speed, course)

    def _predict_and_gate(
        self, frame: Frame, inp: _Inputs
    ) -> tuple[Estimate | None, tuple[F64, F64] | None]:
        """The filter's prediction, and the fresh fix if the gate lets it through: a fix
        that the prediction cannot explain does not touch the filter."""
        tr = self.tracker
        prediction = None
        if tr is not None and tr.initialized:
            prediction = tr.predict(inp.delta, inp.dt, inp.speed, inp.course)
        use_gps = inp.fresh_gps
        if prediction is not None and inp.fresh_gps is not None:
            if gps_nis(prediction, *inp.fresh_gps) > self.config.gps_gate_chi2:
                use_gps = None
                self._gated += 1
                self.counts["gps_gated"] += 1
            else:
                self._gated = 0
        if use_gps is not None and frame.gps is not None:
            self._gps_motion.accept(frame.gps.timestamp_ns, *use_gps)
        return prediction, use_gps

    def _tiles(self, inp: _Inputs, prediction: Estimate | None) -> tuple[Tile | None, Tile | None]:
        """The per-frame tile (on the fix) and the filter's tile (around the prediction;
        before the filter starts, the per-frame tile or a search tile)."""
        c, gps, tr = self.config, inp.gps, self.tracker
        pf_tile = None
        if gps is not None:
            pf_tile = self._tile(gps[0][0], gps[0][1], self.per_frame_half_m)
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
                f_tile = self._tile(float(prior[0]), float(prior[1]), c.search_half_size_m)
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
        self,
        enc: EncodedFrame | None,
        inp: _Inputs,
        prediction: Estimate | None,
        use_gps: tuple[F64, F64] | None,
        v: _Volumes,
        out: FrameResult,
    ) -> None:
        """Initialize or update the tracker, then the GPS hypothesis test."""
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
                    self._fits = [*self._fits, tr.log_ml][-self.config.relocalize_fit_window :]
            elif prediction is not None:
                out.filtered = prediction
            out.filtered = self._hypothesis(
                enc, inp.delta, inp.dt, inp.speed, inp.fresh_gps, v.pf_tile, v.pf_lik, out.filtered
            )
        out.volume, out.tile = v.f_vol, v.f_tile

    def _record(
        self, inp: _Inputs, use_gps: tuple[F64, F64] | None, v: _Volumes, out: FrameResult
    ) -> None:
        """The smoother's inputs of this frame."""
        c = self.config
        modes: list[VolumeMode] = []
        if c.smooth:
            # the GPS tile's modes only where the fix disagrees with the filter (it may be
            # lost); elsewhere they add nothing but that tile's centre pull toward the fix
            gated = inp.fresh_gps is not None and use_gps is None
            modes = self._modes(
                v.lik if v.lik is not None else v.pf_lik, v.pf_lik if gated else None, out.filtered
            )
        motion = None
        tr = self.tracker  # the GPS hypothesis may have replaced it
        if inp.delta is None and tr is not None and tr.initialized and inp.dt is not None:
            motion = tr.velocity_increment(inp.dt)
        initial = out.filtered.pose if out.filtered is not None else out.per_frame
        gps = use_gps if c.smooth_gps else None
        self.records.append(_Record(inp.t, inp.delta, motion, modes, gps, initial, out.per_frame))

    def _modes(
        self,
        lik: VolumeLikelihood | None,
        gps_lik: VolumeLikelihood | None,
        est: Estimate | None = None,
    ) -> list[VolumeMode]:
        """The filter tile's top modes, its peak near the filter's estimate ``est`` (the
        local evidence the filter followed, which the global top modes miss when the
        volume is weak), and, when the GPS tile is another tile, the GPS tile's top modes;
        their weights on one scale (``VolumeLikelihood.offset``), best first, duplicates
        (the same peak found twice) dropped."""
        c = self.config
        near = None
        if est is not None and c.num_local_modes > 0:
            sd_m = float(np.sqrt(max(np.linalg.eigvalsh(est.covariance[:2, :2]).max(), 0.0)))
            sd_deg = float(np.sqrt(max(est.covariance[2, 2], 0.0)))
            near = (est.pose, float(np.clip(3 * sd_m, 2.0, 8.0)),
                    float(np.clip(3 * sd_deg, 10.0, 45.0)))  # fmt: skip
        sources: list[tuple[VolumeLikelihood | None, int, Any]] = [(lik, c.num_modes, None)]
        if near is not None:
            sources.append((lik, c.num_local_modes, near))
        if gps_lik is not lik:
            sources.append((gps_lik, c.num_gps_tile_modes, None))
        out: list[VolumeMode] = []
        filter_mass = 0.0  # of the filter tile's volume in its modes
        tempered: dict[int, VolumeLikelihood] = {}  # each volume re-tempered once
        for lk, k, region in sources:
            if lk is None or k <= 0:
                continue
            ls = tempered.setdefault(id(lk), lk.with_temperature(c.smoother_temperature))
            for m in ls.modes(k, near=region):
                if any(np.array_equal(m.pose, o.pose) for o in out):
                    continue
                if lk is lik:
                    filter_mass += float(np.exp(m.log_weight))
                out.append(dataclasses.replace(m, log_weight=m.log_weight + ls.offset))
        if c.smoother_null_mode and lik is not None and id(lik) in tempered:
            out.append(self._null_mode(tempered[id(lik)], max(1.0 - filter_mass, 1e-3), est))
        out.sort(key=lambda m: -m.log_weight)
        return out

    @staticmethod
    def _null_mode(ls: VolumeLikelihood, mass: float, est: Estimate | None) -> VolumeMode:
        """Max-mixture's null hypothesis (Olson & Agarwal): the (smoother-tempered) volume
        ``ls``'s mass outside its modes, as a Gaussian as wide as the tile (a uniform's
        moments) at its centre. A flat volume, whose modes are noise, then weighs on the
        smoother no more than the tile itself says; a peaked one leaves the null little
        mass."""
        g = ls.grid
        w, h = g.width * g.resolution, g.height * g.resolution
        centre = g.pixel_to_world(np.array([(g.width - 1) / 2, (g.height - 1) / 2]))
        yaw = float(est.pose[2]) if est is not None else 0.0
        cov = np.diag([w * w / 12.0, h * h / 12.0, 360.0**2 / 12.0])
        pose = np.array([centre[0], centre[1], yaw])
        return VolumeMode(pose, cov, float(np.log(mass)) + ls.offset, float("-inf"))

    def _hypothesis(
        self,
        enc: EncodedFrame | None,
        delta: F64 | None,
        dt: float | None,
        speed: tuple[float, float] | None,
        fix: tuple[F64, F64] | None,
        gps_tile: Tile | None,
        gps_lik: VolumeLikelihood | None,
        est: Estimate | None,
    ) -> Estimate | None:
        """Relocalization by image evidence. When ``relocalize_after`` fixes in a row fail
        the gate, a second filter starts from the GPS tile's volume and the fix; both run
        for ``relocalize_frames`` frames (the second on tiles around its own prediction),
        and the second replaces the first only if its summed log marginal likelihood
        (unnormalized scores, so the two tiles compare) is higher by
        ``relocalize_margin_nats``. A fix that passes the gate ends the test."""
        c = self.config
        tr = self.tracker
        if tr is None or self.spawn is None or c.relocalize_margin_nats <= 0:
            return est
        h = self._hyp
        if h is not None and (self._gated == 0 or enc is None):
            self._hyp = None  # the GPS agrees again (or no image): nothing to decide
            return est
        if h is None:
            if self._gated < c.relocalize_after or gps_lik is None or fix is None:
                return est
            if gps_tile is None:
                return est
            new = self.spawn()
            new.initialize(gps_lik, fix[0], fix[1], speed[0] if speed is not None else None)
            first = new.update(gps_lik, fix[0], fix[1])
            cur = len(self.records)
            level = float(np.median(self._fits)) if self._fits else None
            self._hyp = _Hypothesis(new, start=max(cur - self._gated + 1, 0), main_level=level)
            self._hyp.poses[cur] = first.pose.copy()
            self.counts["gps_hypotheses"] += 1
            return est
        assert enc is not None
        pred = h.tracker.predict(delta, dt, speed)
        tile = self._tile_around(pred)
        lk = self._likelihood(enc, tile, crop=True)[1] if tile is not None else None
        h.poses[len(self.records)] = h.tracker.update(lk, None, None).pose.copy()
        if lk is None or h.tracker.log_ml is None:
            return est  # no image evidence for the hypothesis on this frame
        h.frames += 1
        h.log_ml += h.tracker.log_ml
        h.contrast += h.tracker.log_ml - lk.uniform_log_ml
        # a filter without a volume (its tile off the map) explains the image no better
        # than a uniform guess over the hypothesis's tile
        h.main_log_ml += tr.log_ml if tr.log_ml is not None else lk.uniform_log_ml
        margin = h.log_ml - h.main_log_ml
        # the thresholds are in nats of a panorama's evidence: a pinhole frame's tempered
        # log-likelihoods differ by less for the same evidence (VolumeMatcher.evidence_scale)
        k = self.matcher.evidence_scale(enc)
        win, lose = k * c.relocalize_margin_nats, k * c.relocalize_reject_nats
        decided = h.frames >= c.relocalize_min_frames and (margin >= win or margin <= -lose)
        if not decided and h.frames < c.relocalize_frames:
            return est
        self._hyp = None
        # a first filter that explains its images as well as while the GPS agreed with it
        # is not lost: the GPS is (a similar street elsewhere may score higher)
        still_fits = (
            c.relocalize_fit_drop_nats > 0
            and h.main_level is not None
            and h.main_level - h.main_log_ml / h.frames < k * c.relocalize_fit_drop_nats
        )
        # a second filter no better than a uniform guess over its own tiles has found no
        # place: its lead is the tile's overall score level, not a match
        flat = (
            c.relocalize_min_contrast_nats > 0
            and h.contrast / h.frames < k * c.relocalize_min_contrast_nats
        )
        if margin < win or still_fits or flat:
            self.counts["gps_hypotheses_rejected"] += 1
            self.counts["gps_hypotheses_rejected_fit"] += margin >= win and still_fits
            self.counts["gps_hypotheses_rejected_flat"] += margin >= win and flat and not still_fits
            self._gated = 0  # test again only after relocalize_after more rejected fixes
            return est
        self.tracker = h.tracker
        self._fits = []
        self._gated = 0
        self.counts["relocalized"] += 1
        # the smoother: no motion link across the jump, the test frames started from the
        # new filter's estimates (the streak before it from its per-frame poses)
        for i in range(h.start, len(self.records)):
            r = self.records[i]
            p = h.poses.get(i, r.per_frame)
            if p is not None:
                r.initial = p
        if h.start < len(self.records):
            self.records[h.start].break_before = True
        logger.warning("relocalized on the GPS tile (image evidence %+.1f nats over %d frames)",
                       h.log_ml - h.main_log_ml, h.frames)  # fmt: skip
        return h.tracker.update(None, fix[0], fix[1]) if fix is not None else est

    # ------------------------------------------------------------ smoothing

    def smoother_config(self, num_modes: int) -> SmootherConfig:
        """The smoother's config: its defaults, the run's sensor noise (the filter's)."""
        n = self.config.noise
        return smoother_config(
            num_modes=num_modes,
            odometry=n.odometry,
            no_odometry_inflation=n.no_odometry_inflation,
        )

    def smooth(self) -> tuple[list[int], F64, F64] | None:
        """Batch smoothing: (timestamps_ns, poses ``[N x 3]``, their marginal covariances
        ``[N x 3 x 3]`` (x_m, y_m, yaw_deg)) from the first frame with an estimate on, or
        None (nothing to smooth)."""
        t0 = time.perf_counter()
        recs = self.records
        first = next((i for i, r in enumerate(recs) if r.initial is not None), None)
        if first is None:
            return None
        recs = recs[first:]
        init = []
        prev: F64 | None = None
        for r in recs:
            if r.initial is not None:
                p = np.asarray(r.initial, np.float64)
            elif r.break_before and r.per_frame is not None:
                p = np.asarray(r.per_frame, np.float64)
            else:
                assert prev is not None
                d = r.delta if r.delta is not None else r.motion
                p = compose(prev, d if d is not None else np.zeros(3))
            init.append(p)
            prev = p
        # odometry at the filter's estimate of its scale factor (VO errs by a scale that
        # lasts the whole sequence; the filter's particles carry it, the smoother's
        # BetweenFactors do not): the final filter's estimate, informed by every frame
        scale = self.tracker.odometry_scale() if self.tracker is not None else 1.0
        deltas = [_scaled(r.delta, scale) for r in recs[1:]]
        motions = [r.motion for r in recs[1:]]
        modes = [r.modes for r in recs]
        cfg = self.smoother_config(max(1, *(len(m) for m in modes)))  # every one of them
        res = smooth_batch(
            np.stack(init), deltas, modes, [r.gps for r in recs], cfg,
            covariances=True, motions=motions, breaks=[r.break_before for r in recs[1:]],
        )  # fmt: skip
        self.timings["smooth_s"] += time.perf_counter() - t0
        self.counts["smoothed"] = len(recs)
        assert res.covariances is not None
        return [r.timestamp_ns for r in recs], res.poses, res.covariances


def _scaled(delta: F64 | None, scale: float) -> F64 | None:
    if delta is None or scale == 1.0:
        return delta
    out = np.array(delta, np.float64)
    out[:2] *= scale
    return out


def _crop(vol: F32, log_ev: float, tile: Tile, px: int) -> tuple[F32, float, Tile]:
    """``px`` cells cut from each side of a volume ``[K, H, W]`` on ``tile``: renormalized
    over what is left, its log-evidence moved by the same amount (``volume + log_ev``,
    the unnormalized score, is unchanged), and the tile cut to match."""
    inner = np.ascontiguousarray(vol[:, px:-px, px:-px])
    lse = logsumexp(inner)
    g = tile.grid
    grid = dataclasses.replace(
        g, x0=g.x0 + px * g.resolution, y0=g.y0 - px * g.resolution,
        width=g.width - 2 * px, height=g.height - 2 * px,
    )  # fmt: skip
    cut = Tile(np.ascontiguousarray(tile.raster[:, px:-px, px:-px]), grid, tile.center_xy)
    return (inner - np.float32(lse)).astype(np.float32), log_ev + lse, cut
