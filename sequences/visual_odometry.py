"""Monocular visual odometry from a log's images, with OpenCV: odometry for logs that have
none (phones, dashcams, Mapillary).

Per consecutive frame pair:

1. The view: a pinhole frame as it is (undistorted with its K and D), a panorama's
   forward-looking pinhole crop (``hfov_deg``, ``rho_track.camera.pinhole_from_equirect``),
   in grey at ``width`` pixels. For panoramas the heading change is first found on the
   whole panorama (phase correlation of the horizon bands: any turn, no features) and
   the second frame's crop looks that much back, where the first looked, so the
   features of a sharp turn stay in both views; the essential matrix then gives the
   residual rotation and the direction of travel.
2. Features: Shi-Tomasi corners (``cv2.goodFeaturesToTrack``) tracked with pyramidal
   Lucas-Kanade into the next view and back (forward-backward error below
   ``max_fb_error_px``), re-detected every frame.
3. Geometry: ``cv2.findEssentialMat`` (RANSAC, threshold ``ransac_px`` in the view's
   pixels) and ``cv2.recoverPose``: the rotation (its yaw about the camera's vertical
   axis is the heading change) and the unit translation direction in the camera frame
   (x right, y down, z forward) -> the direction of travel in the body frame (x forward,
   y left).
4. Rejection: fewer than ``min_inliers`` inliers, or a median feature motion below
   ``min_parallax_px`` once the rotation is removed (standing still, or only rotating: no
   direction of travel), gives no increment for that frame, counted by reason in
   ``stats``: never a wrong one. The older frame then stays the reference (up to
   ``max_skip`` frames), so the next increment spans the gap.
5. Scale (monocular VO has none): from GPS, robustly: the distance between the fixes at
   the ends of a sliding window of ``scale_window`` frames over the length of the unit-
   step VO path between the same frames (chord over chord, so curves do not bias it),
   the median over the last windows; GPS noise averages over the window and a jumped fix
   only moves one window's ratio. Before a window fills, or without GPS, ``speed_prior``
   (``default_step_m``) is used, and callers (the localizer) may pass their own step.

The output is an odometry pose chain ``(x_m, y_m, yaw_deg)`` in a drifting "odom" frame
starting at (0, 0, 0), as a log's /odom; frames without an increment repeat no pose (their
odometry is None) and the chain continues from the last pose.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.camera import pinhole_from_equirect
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.geo import compose
from sequences.frame import Frame

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class VoConfig:
    hfov_deg: float = 100.0  # the panorama's forward crop
    width: int = 480  # view width, px (height: 3/4 of it for a crop)
    max_corners: int = 600
    corner_quality: float = 0.005
    min_distance_px: float = 8.0
    max_fb_error_px: float = 1.0
    ransac_px: float = 1.0
    min_inliers: int = 40
    min_parallax_px: float = 0.6  # median track length below this: no translation
    scale_window: int = 10  # frames
    scale_windows: int = 5  # the median over this many recent windows
    default_step_m: float = 1.0  # step before GPS gives a scale
    # without GPS, scale the increments by the localized track's own recent step
    # (``followed_step_m``); False: they stay without a scale (direction and turn only)
    track_scale: bool = True
    max_skip: int = 3  # frames a failed pair may keep the older reference
    view_yaws_deg: tuple[float, ...] = (0.0, 120.0, -120.0)  # panorama crops, tried in order
    # the camera travels forward (a vehicle, a walker facing ahead): a translation pointing
    # backwards is the sign ambiguity of a far-field view, flipped; False for free motion
    forward_motion: bool = True
    # CLAHE on the grey image: on, off, or auto (frames whose p1-p99 range is below 100
    # grey levels: night, fog; measured to help there and to cost turns on clean frames)
    equalize: str = "auto"

    def __post_init__(self) -> None:
        if not 10.0 <= self.hfov_deg <= 150.0:
            raise ConfigError(f"VO hfov_deg must be in [10, 150], got {self.hfov_deg}")
        if self.equalize not in ("auto", "on", "off"):
            raise ConfigError(f"VO equalize must be auto, on or off, got {self.equalize!r}")
        if self.width < 64 or self.min_inliers < 8 or self.scale_window < 2 or self.max_skip < 1:
            raise ConfigError(
                "VO needs width >= 64, min_inliers >= 8, scale_window >= 2, max_skip >= 1"
            )
        check(
            self,
            positive=("corner_quality", "max_fb_error_px", "ransac_px", "default_step_m"),
            non_negative=("min_distance_px", "min_parallax_px"),
            fraction=("corner_quality",),  # OpenCV's qualityLevel, of the best corner's
            # fewer corners than inliers needed: no pair could ever give an increment
            at_least={"max_corners": self.min_inliers, "scale_windows": 1},
        )
        yaws = self.view_yaws_deg
        if not yaws or not all(math.isfinite(y) and -180.0 <= y <= 180.0 for y in yaws):
            raise ConfigError(
                f"VoConfig.view_yaws_deg must be one or more yaws in [-180, 180], got {yaws!r}"
            )


@dataclass(frozen=True)
class VoIncrement:
    """The motion between two frames in the first's body frame."""

    forward_m: float
    left_m: float
    dyaw_deg: float  # compass (clockwise) heading change
    inliers: int
    scale_from_gps: bool
    covariance: F64  # [3 x 3] over (forward m, left m, dyaw deg)


@dataclass
class _Prev:
    """A frame as VO keeps it; as the reference, the last frame an increment was measured
    to (or the first)."""

    grey: NDArray[np.uint8]  # the forward view
    K: F64
    pano: NDArray[np.uint8] | None = None  # grey panorama (equirectangular frames)
    age: int = 0  # frames since it, as the reference


class VisualOdometry:
    """Feed frames in order with :meth:`step`; each returns the frame's odometry pose
    (the first frame: the origin), or None when its pair gave no increment."""

    def __init__(self, config: VoConfig | None = None) -> None:
        self.cfg = config or VoConfig()
        self.stats: Counter[str] = Counter()
        self.pose = np.zeros(3)
        self._prev: _Prev | None = None
        n = self.cfg.scale_window + 1  # the windows' ends: VO positions and fixes per frame
        self._unit_path: deque[F64] = deque(maxlen=n)
        self._gps: deque[F64 | None] = deque(maxlen=n)
        self._unit_pose = np.zeros(3)
        self._ratios: deque[float] = deque(maxlen=self.cfg.scale_windows)
        self.last: VoIncrement | None = None
        self._followed: F64 | None = None  # the localizer's last position (``follow``)
        self._followed_steps: deque[float] = deque(maxlen=self.cfg.scale_windows)
        self._clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))

    # ------------------------------------------------------------ views

    def __getstate__(self) -> dict[str, object]:
        """Picklable (a resumable ``localize`` saves it): OpenCV's CLAHE is rebuilt."""
        state = dict(self.__dict__)
        state.pop("_clahe", None)
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))

    def view(self, frame: Frame) -> _Prev:
        """What VO keeps of a frame: the grey forward view and its K, and for a panorama
        the grey panorama (further crops are rendered from it)."""
        if frame.image is None:
            raise ConfigError("visual odometry needs decoded images")
        c = self.cfg
        cam = frame.camera
        grey_full = np.asarray(cv2.cvtColor(np.ascontiguousarray(frame.image),
                                            cv2.COLOR_RGB2GRAY), np.uint8)  # fmt: skip
        if c.equalize == "on" or (c.equalize == "auto" and _low_contrast(grey_full)):
            grey_full = np.asarray(self._clahe.apply(grey_full), np.uint8)
        if cam.model == "equirectangular":
            crop, K = self._crop(grey_full, 0.0)
            return _Prev(crop, K, pano=grey_full)
        if cam.K is None:
            raise ConfigError("visual odometry on a pinhole frame needs its calibration")
        s = c.width / cam.width
        size = (c.width, round(cam.height * s))
        K = np.asarray(cam.K, np.float64) * np.array([[s], [s], [1.0]])
        img = np.asarray(cv2.resize(grey_full, size, interpolation=cv2.INTER_AREA), np.uint8)
        if any(cam.D):
            img = np.asarray(cv2.undistort(img, K, np.asarray(cam.D, np.float64)), np.uint8)
        return _Prev(img, K)

    def _crop(
        self, pano: NDArray[np.uint8], yaw_deg: float, turn_deg: float = 0.0
    ) -> tuple[NDArray[np.uint8], F64]:
        """The pinhole crop of a grey panorama looking ``yaw_deg`` (clockwise) off its
        heading, after turning the panorama by ``turn_deg`` (a column roll, to the
        nearest column: the remap tables stay those of the few fixed ``yaw_deg``)."""
        c = self.cfg
        if turn_deg:
            pano = np.roll(pano, -round(turn_deg * pano.shape[1] / 360.0), axis=1)
        img, K = pinhole_from_equirect(pano, (c.width, c.width * 3 // 4), c.hfov_deg, yaw_deg)
        return np.asarray(img, np.uint8), K

    @staticmethod
    def panorama_yaw(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> float:
        """The heading change (deg, clockwise) from panorama ``a`` to ``b``: the horizontal
        shift of their horizon bands by phase correlation (a turn to the right moves the
        scene towards lower columns; the panorama wraps, as phase correlation assumes)."""
        w = 360
        h = max(8, a.shape[0] * w // a.shape[1])
        band = slice(int(0.3 * h), int(0.7 * h))
        fa = cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA)[band].astype(np.float32)
        fb = cv2.resize(b, (w, h), interpolation=cv2.INTER_AREA)[band].astype(np.float32)
        (dx, _), _ = cv2.phaseCorrelate(fa, fb)
        return float(-dx * 360.0 / w)

    # ------------------------------------------------------------ geometry

    def relative_motion(
        self, a: NDArray[np.uint8], b: NDArray[np.uint8], K: F64
    ) -> tuple[float, F64, int] | str:
        """(dyaw_deg, unit direction of travel [forward, left], inliers) from view ``a``
        to view ``b``, or why there is none."""
        c = self.cfg
        pa = cv2.goodFeaturesToTrack(a, c.max_corners, c.corner_quality, c.min_distance_px)
        if pa is None or len(pa) < c.min_inliers:
            return "too few features"
        pb, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pa, None, winSize=(21, 21), maxLevel=3)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, pb, None, winSize=(21, 21), maxLevel=3)
        fb = np.linalg.norm((back - pa).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < c.max_fb_error_px)
        pa, pb = pa.reshape(-1, 2)[ok], pb.reshape(-1, 2)[ok]
        if len(pa) < c.min_inliers:
            return "too few tracks"
        E, mask = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, c.ransac_px)
        if E is None or E.shape != (3, 3):
            return "no essential matrix"
        n, R, t, mask = cv2.recoverPose(E, pa, pb, K, mask=mask)
        inl = mask.ravel() > 0
        if n < c.min_inliers:
            return "too few inliers"
        # parallax: the flow left after removing the rotation (the infinite homography)
        H = K @ R @ np.linalg.inv(K)
        pr = cv2.perspectiveTransform(pa[inl].reshape(-1, 1, 2), H).reshape(-1, 2)
        parallax = float(np.median(np.linalg.norm(pb[inl] - pr, axis=1)))
        # R, t map points of camera a to camera b: X_b = R X_a + t; camera b's centre in
        # a's frame is -R^T t; its yaw: rotation about the camera's y (down) axis
        centre = (-R.T @ t).ravel()
        fwd_b = R[2]  # camera b's z (forward) axis in a's frame: row 2 of R
        dyaw = math.degrees(math.atan2(fwd_b[0], fwd_b[2]))  # towards +x (right): clockwise
        if parallax < c.min_parallax_px:
            return "no parallax (standing or rotating only)"
        fwd, left = float(centre[2]), float(-centre[0])
        norm = math.hypot(fwd, left)
        if norm < 1e-6:
            return "no parallax (standing or rotating only)"
        return dyaw, np.array([fwd, left]) / norm, int(n)

    def _pair(self, prev: _Prev, cur: _Prev) -> tuple[tuple[float, F64, int] | str, float]:
        """The relative motion of a pair (or why there is none: the forward view's
        reason) and the coarse (panorama) turn. A panorama: the second frame looks where
        the first looked (the turn from phase correlation), so features stay in view
        through any turn; when the forward crops give nothing (a wall, a blank sky), the
        side crops of the SUM split are tried in turn (``view_yaws_deg``), the direction
        of travel of the first that works turned into the body frame."""
        if prev.pano is None or cur.pano is None:
            return self._forward(self.relative_motion(prev.grey, cur.grey, cur.K)), 0.0
        w = cur.pano.shape[1]  # the turn to the nearest column: the one the crops apply
        coarse = round(self.panorama_yaw(prev.pano, cur.pano) * w / 360.0) * 360.0 / w
        why = ""
        for yaw in self.cfg.view_yaws_deg:
            a = prev.grey if yaw == 0.0 else self._crop(prev.pano, yaw)[0]
            b, K = (cur.grey, cur.K) if yaw == coarse == 0.0 else self._crop(cur.pano, yaw, -coarse)
            rel = self.relative_motion(a, b, K)
            if isinstance(rel, str):
                why = why or rel
                continue
            y = math.radians(yaw)  # the crop's axes in the body: forward, left
            f, left = rel[1]
            body = np.array([f * math.cos(y) + left * math.sin(y),
                             -f * math.sin(y) + left * math.cos(y)])  # fmt: skip
            if yaw != 0.0:
                self.stats["side view used"] += 1
            return self._forward((rel[0], body, rel[2])), coarse
        return why, coarse

    def _forward(self, rel: tuple[float, F64, int] | str) -> tuple[float, F64, int] | str:
        """``forward_motion``: a direction of travel pointing backwards in the body frame
        is the sign that a far-field view leaves open, flipped. In the body frame, not a
        crop's: a side crop's own forward is not the direction of travel (flipped there, a
        rendered drive's side-crop increments pointed backwards, 25 of 143)."""
        if isinstance(rel, str) or not self.cfg.forward_motion or rel[1][0] >= 0:
            return rel
        return rel[0], -rel[1], rel[2]

    # ------------------------------------------------------------ scale

    @property
    def has_gps_scale(self) -> bool:
        """Whether GPS has given the increments a scale yet."""
        return bool(self._ratios)

    def follow(self, xy: F64 | None) -> None:
        """The localizer's position of the frame just stepped (None: not localized). Without
        GPS the distance between consecutive ones, the median of the recent ones, is the
        scale ``followed_step_m`` the caller can give the next increments."""
        if xy is not None and self._followed is not None:
            self._followed_steps.append(float(np.linalg.norm(np.asarray(xy) - self._followed)))
        elif xy is None:
            self._followed_steps.clear()
        self._followed = None if xy is None else np.asarray(xy, np.float64).copy()

    @property
    def followed_step_m(self) -> float | None:
        """The step (m per frame) of the positions given to ``follow``, once there are 3."""
        s = self._followed_steps
        return float(np.median(s)) if len(s) >= 3 else None

    def _scale(self, gps_xy: F64 | None) -> tuple[float, bool]:
        """The current step length (m per frame) and whether it comes from GPS: the chord
        ratio over the longest window (``scale_window``, halved down to 4 frames) whose
        VO chord is at least half its length (a window around a U-turn says nothing),
        the median over the recent ones."""
        self._gps.append(gps_xy)
        self._unit_path.append(self._unit_pose[:2].copy())
        w = self.cfg.scale_window
        while w >= 4:
            if len(self._unit_path) > w:
                g0, g1 = self._gps[-1 - w], self._gps[-1]
                vo = float(np.linalg.norm(self._unit_path[-1] - self._unit_path[-1 - w]))
                if g0 is not None and g1 is not None and vo > 0.5 * w:
                    self._ratios.append(float(np.linalg.norm(g1 - g0)) / vo)
                    break
            w //= 2
        if self._ratios:
            return float(np.median(self._ratios)), True
        return self.cfg.default_step_m, False

    # ------------------------------------------------------------ the loop

    def step(self, frame: Frame, step_m: float | None = None) -> F64 | None:
        """The frame's odometry pose (the first frame: the origin), or None when its pair
        gave no increment. After a failed pair the older frame stays the reference (up to
        ``max_skip`` frames), so the next increment spans the gap and the chain loses no
        motion. ``step_m`` overrides the GPS scale (metres per frame, e.g. the filter's)."""
        cur = self.view(frame)
        gps = None
        if frame.gps is not None and np.all(np.isfinite(frame.gps.xy)):
            gps = np.asarray(frame.gps.xy, np.float64)
        self.last = None
        prev = self._prev
        if prev is None or prev.grey.shape != cur.grey.shape:
            self.stats["first frame" if prev is None else "view size changed"] += 1
            self._prev = cur
            self._scale(gps)
            return self.pose.copy() if prev is None else None
        prev.age += 1
        rel, coarse = self._pair(prev, cur)
        if isinstance(rel, str):
            self.stats[rel] += 1
            if prev.age >= self.cfg.max_skip:  # give the gap up: start from this frame
                self._prev = cur
            self._scale(gps)  # the window keeps time; the unit path does not move
            return None
        self._prev = cur
        residual, direction, inliers = rel
        dyaw = coarse + residual
        frames = prev.age  # frames the increment spans (constant speed across a gap)
        self._unit_pose = compose(self._unit_pose, np.array([*(direction * frames), dyaw]))
        scale, from_gps = self._scale(gps)
        if step_m is not None:
            scale, from_gps = float(step_m), False
        scale *= frames
        inc = np.array([direction[0] * scale, direction[1] * scale, dyaw])
        sd_yaw = 0.05 + 2.0 / math.sqrt(inliers)  # deg
        sd_len = 0.05 * scale + (0.0 if from_gps else 0.3 * scale)
        cov = np.diag([sd_len**2, (0.02 * scale + 0.05) ** 2, sd_yaw**2])
        self.last = VoIncrement(inc[0], inc[1], dyaw, inliers, from_gps, cov)
        self.pose = compose(self.pose, inc)
        self.stats["increments"] += 1
        return self.pose.copy()


def _low_contrast(grey: NDArray[np.uint8]) -> bool:
    lo, hi = np.percentile(grey[::4, ::4], (1, 99))
    return bool(hi - lo < 100)


def write_vo_log(
    src: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: VoConfig | None = None,
    progress: Callable[[int], None] | None = None,
    topics: Mapping[str, str] | None = None,
    origin: tuple[float, float] | None = None,
) -> tuple[Path, Counter[str]]:
    """``src`` with its /odom replaced by visual odometry from its images (a frame whose
    pair gave no increment has no /odom); the metadata says so (``odometry_source``,
    ``vo``). Images are copied as they are. Returns the path and VO's counts."""
    from sequences.log.reader import open_log
    from sequences.log.writer import LogWriter

    cfg = config or VoConfig()
    reader = open_log(src, topics=topics, origin=origin)
    extra = {**reader.meta.extra, "odometry_source": "visual_odometry",
             "vo": json.dumps(asdict(cfg))}  # fmt: skip
    vo = VisualOdometry(cfg)
    with LogWriter(out, dataclasses.replace(reader.meta, extra=extra)) as w:
        for f in reader:
            f = dataclasses.replace(f, odom=vo.step(f))
            w.write(f, image_bytes=f.extra.get("image_bytes"),
                    image_format=f.extra.get("image_format"))  # fmt: skip
            if progress is not None:
                progress(1)
    return w.path, vo.stats
