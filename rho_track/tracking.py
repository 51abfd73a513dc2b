"""One sequence, frame by frame: tiles, volumes, the filter, and the smoother at the end.

Per frame (``SequenceTracker.step``):

1. GPS: a fix is used when it is finite with a usable covariance (else the configured
   default sigma); a fix already used by the previous frame (GPS slower than the camera)
   is not applied to the filter twice.
2. Odometry: the increment ``between(odom[i-1], odom[i])``; None (constant velocity in
   the filter and the smoother) when either pose is missing.
3. Filter tile: centred on the filter's prediction, half-size from its uncertainty
   (``filters.suggest_tile``, rounded up to ``tile_step_m``; ``adaptive_tile=False`` keeps
   the model's tile size). Before the filter starts: the GPS tile, or without GPS a search
   tile of ``search_half_size_m`` around the prior position.
4. per_frame tile: the model's tile size on the frame's own GPS fix (the single-image
   protocol); without GPS (or with a fix off the map), the filter's tile. When both tiles
   coincide the matching is shared; the views are encoded once per frame either way.
5. A tile whose centre is off the map, or that holds no map data, gives no volume: the
   frame is counted, the filter only predicts (and takes the GPS fix).
6. The filter updates with the volume (and the weak robust GPS term); the frame's
   measurement for the smoother is its filter volume's top modes (else the per_frame one's).
7. Relocalization: the filter's tiles follow its own prediction, so once it is lost (a wrong
   lock, e.g. a 180 deg flip on a symmetric street) no volume can bring it back, and the
   GPS term, robust to outliers, gives up beyond ~45 m. When ``relocalize_after``
   consecutive fresh fixes are farther than ``relocalize_gate_m`` from the prediction, the
   filter restarts from the GPS fix and the frame's GPS-tile volume. A GPS offset that
   lasts longer than that is followed (the filter cannot tell it from being lost); shorter
   jumps and outliers are ignored.
8. Likelihood tempering: the filter uses ``log_softmax(volume / 3)``. A calibrated volume is
   right for one frame, but consecutive frames err together (same street, same map gaps),
   so multiplying them as independent evidence is overconfident. Measured on held-out
   sequences 101-103 (80 frames each, not the demo's), the final training export before its
   calibration (T = 1), filtered PR@5m / OR@5deg / ATE: T=1 96.7 / 98.8 / 2.0 m, T=3
   100 / 99.2 / 1.7 m, T=5 98.8 / 97.1 / 2.3 m; with the preliminary epoch-2 checkpoint the
   filter lost track at T=1 (ATE 77 m without relocalization, 17.5 m with it) but not at
   T=3 (2.1 m).

``smooth()`` runs GTSAM batch smoothing (``filters.smooth_batch``) over the frames from
the first estimate on, initialized from the filter (per_frame, then dead reckoning, where
it has no estimate). Memory per frame kept for it: a few modes and a GPS fix.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from filters import Estimate, LikelihoodConfig, Mode, VolumeLikelihood, smooth_batch, suggest_tile
from sequences.frame import Frame

from ._logger import logger
from .errors import TileError
from .geo import between, compose
from .osm.map import OsmMap, Tile
from .trackers import Tracker
from .volumes import EncodedFrame, VolumeMatcher, position_covariance, readout_pose

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class TrackingConfig:
    per_frame_half_size_m: float | None = None  # None: the checkpoint's tile half-size
    adaptive_tile: bool = True  # filter tile sized by its uncertainty
    min_half_size_m: float = 16.0
    max_half_size_m: float = 64.0
    tile_step_m: float = 8.0  # filter tile half-sizes are multiples of this
    search_half_size_m: float = 64.0  # the first tiles without GPS
    default_gps_sigma_m: float = 10.0  # for fixes without a usable covariance
    initial_xy: tuple[float, float] | None = None  # prior position without GPS (ENU m)
    num_modes: int = 3  # smoother measurement components per frame
    smooth: bool = True
    smooth_gps: bool = True  # robust GPS factors in the smoother
    likelihood_temperature: float = 3.0  # extra tempering of the filter's likelihood (8.)
    relocalize_after: int = 10  # fresh fixes far from the filter before it restarts (0: never)
    relocalize_gate_m: float = 50.0  # "far"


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
    delta: F64 | None  # from the previous frame
    modes: list[Mode]
    gps: tuple[F64, F64] | None
    initial: F64 | None


@dataclass
class SequenceTracker:
    osm: OsmMap
    matcher: VolumeMatcher
    tracker: Tracker | None  # None: per_frame only
    config: TrackingConfig = field(default_factory=TrackingConfig)
    counts: Counter[str] = field(default_factory=Counter)
    timings: dict[str, float] = field(default_factory=lambda: defaultdict(float))  # s per stage
    records: list[_Record] = field(default_factory=list)
    _prev_odom: F64 | None = None
    _last_fix_t: int | None = None
    _far: int = 0  # consecutive fresh fixes far from the filter's prediction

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
            cov = np.eye(2) * self.config.default_gps_sigma_m**2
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

    def _half(self, est: Estimate) -> float:
        c = self.config
        if not c.adaptive_tile:
            return self.per_frame_half_m
        _, half = suggest_tile(
            est, min_half_size_m=c.min_half_size_m, max_half_size_m=c.max_half_size_m
        )
        return float(min(np.ceil(half / c.tile_step_m) * c.tile_step_m, c.max_half_size_m))

    # ------------------------------------------------------------ one frame

    def step(self, frame: Frame) -> FrameResult:
        c = self.config
        t0 = time.perf_counter()
        gps = self._gps(frame)
        delta = self._delta(frame)
        fresh_gps = gps if gps is not None and frame.gps is not None else None
        if fresh_gps is not None and frame.gps is not None:
            if self._last_fix_t == frame.gps.timestamp_ns:
                fresh_gps = None
                self.counts["gps_reused"] += 1
            self._last_fix_t = frame.gps.timestamp_ns
        tr = self.tracker
        prediction = tr.predict(delta) if tr is not None and tr.initialized else None
        # tiles
        pf_tile = None
        if gps is not None:
            pf_tile = self._tile(gps[0][0], gps[0][1], self.per_frame_half_m)
            self.counts["gps_off_map"] += pf_tile is None
        f_tile = None
        if tr is not None:
            if prediction is not None:
                f_tile = self._tile(prediction.pose[0], prediction.pose[1], self._half(prediction))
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
        t1 = time.perf_counter()
        self.timings["inputs_s"] += t1 - t0
        # volumes
        enc: EncodedFrame | None = None
        if pf_tile is not None or f_tile is not None:
            enc = self.matcher.encode(frame)
            if enc is None:
                self.counts["pinhole_without_calibration"] += 1
        t2 = time.perf_counter()
        self.timings["encode_s"] += t2 - t1
        out = FrameResult()
        f_vol = pf_vol = None
        if enc is not None and f_tile is not None:
            f_vol = self.matcher.volume(enc, f_tile)
        t3 = time.perf_counter()
        self.timings["match_filter_s"] += t3 - t2
        if enc is not None and pf_tile is not None:
            pf_vol = f_vol if pf_tile is f_tile else self.matcher.volume(enc, pf_tile)
        elif f_vol is not None:
            pf_vol, pf_tile = f_vol, f_tile
        t4 = time.perf_counter()
        self.timings["match_per_frame_s"] += t4 - t3
        if pf_vol is not None and pf_tile is not None:
            out.per_frame = readout_pose(pf_vol, pf_tile.grid)
            out.per_frame_cov = position_covariance(pf_vol, pf_tile.grid, out.per_frame[:2])
        # filter
        lik = None
        meas_vol, meas_tile = (f_vol, f_tile) if f_vol is not None else (pf_vol, pf_tile)
        lcfg = LikelihoodConfig(temperature=c.likelihood_temperature)
        if f_vol is not None and f_tile is not None:
            lik = VolumeLikelihood(f_vol, f_tile.grid, lcfg)
        g_xy, g_cov = fresh_gps if fresh_gps is not None else (None, None)
        if tr is not None and prediction is not None and fresh_gps is not None:
            far = float(np.hypot(*(prediction.pose[:2] - fresh_gps[0]))) > c.relocalize_gate_m
            self._far = self._far + 1 if far else 0
            if c.relocalize_after and self._far >= c.relocalize_after and pf_vol is not None:
                assert pf_tile is not None
                lik = VolumeLikelihood(pf_vol, pf_tile.grid, lcfg)
                meas_vol, meas_tile = pf_vol, pf_tile
                tr.initialize(lik, *fresh_gps)
                self.counts["relocalized"] += 1
                logger.warning("frame %d: filter %d frames away from GPS, restarted from the "
                               "GPS tile", frame.index, self._far)  # fmt: skip
                self._far = 0
        if tr is not None:
            if not tr.initialized and (lik is not None or gps is not None):
                tr.initialize(lik, gps[0] if gps else None, gps[1] if gps else None)
            if tr.initialized:
                out.filtered = tr.update(lik, g_xy, g_cov)
            elif prediction is not None:
                out.filtered = prediction
        out.volume, out.tile = f_vol, f_tile
        t5 = time.perf_counter()
        self.timings["filter_s"] += t5 - t4
        # smoother inputs
        modes: list[Mode] = []
        if c.smooth and meas_vol is not None and meas_tile is not None:
            ml = lik if lik is not None else VolumeLikelihood(meas_vol, meas_tile.grid)
            modes = ml.modes(c.num_modes)
        initial = out.filtered.pose if out.filtered is not None else out.per_frame
        self.records.append(
            _Record(frame.timestamp_ns, delta, modes, gps if c.smooth_gps else None, initial)
        )
        self.timings["modes_s"] += time.perf_counter() - t5
        self.counts["frames"] += 1
        self.counts["with_volume"] += meas_vol is not None
        self.counts["per_frame"] += out.per_frame is not None
        self.counts["filtered"] += out.filtered is not None
        return out

    # ------------------------------------------------------------ smoothing

    def smooth(self) -> tuple[list[int], F64] | None:
        """Batch smoothing: (timestamps_ns, poses ``[N x 3]``) from the first frame with an
        estimate on, or None (nothing to smooth)."""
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
            else:
                assert prev is not None
                p = compose(prev, r.delta if r.delta is not None else np.zeros(3))
            init.append(p)
            prev = p
        deltas = [r.delta for r in recs[1:]]
        res = smooth_batch(np.stack(init), deltas, [r.modes for r in recs], [r.gps for r in recs])
        self.timings["smooth_s"] += time.perf_counter() - t0
        self.counts["smoothed"] = len(recs)
        return [r.timestamp_ns for r in recs], res.poses
