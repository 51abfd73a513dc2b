"""Monocular visual odometry from a log's images, with OpenCV: odometry for logs that have
none (phones, dashcams, Mapillary).

Per consecutive frame pair:

1. The view: a pinhole frame as it is (undistorted with its K and D), a panorama's
   forward-looking pinhole crop (``hfov_deg``, ``rho_track.camera.pinhole_from_equirect``),
   in grey at ``width`` pixels. For panoramas the heading change is first found on the
   whole panorama (phase correlation of the horizon bands: any turn, no features) and
   the second frame's crop looks that much back, where the first looked, so the
   features of a sharp turn stay in both views (the turn 180 deg from it is tried too,
   and taken when the forward crops agree on it by far more inliers: a street's bands
   look alike ahead and behind); the essential matrix then gives the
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
   only moves one window's ratio. Without GPS, from the ground at the camera's known
   height (``ground_scale``; the log's ``camera_height_m``): ground features (a
   panorama's crop pitched down, ``ground_pitch_deg``; a pinhole view's tracks below the
   horizon) triangulated with the pair's rotation and unit translation lie on a plane
   at the camera height in units of that translation, so the height over it is the
   step's length (the plane is the lowest surface: other points seen below the camera,
   walls, kerbs, cars, are above it, hence its upper quantile ``ground_quantile``); the
   median over the last ``ground_windows`` pairs, once there are three. Without either,
   ``default_step_m``, and callers (the localizer) may pass their own step.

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

from rho_track.camera import pinhole_from_equirect, tilt_rays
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
    # without GPS, the step from the ground plane at the log's camera height (docstring, 5.)
    ground_scale: bool = True
    ground_pitch_deg: float = -15.0  # a panorama's ground crop, pitched down ...
    ground_hfov_deg: float = 80.0  # ... of this field of view
    ground_min_points: int = 8  # triangulated ground points for a pair's estimate
    ground_min_parallax_deg: float = 3.0  # a point's parallax once the rotation is removed
    ground_quantile: float = 0.65  # of the points' heights: the plane (the lowest surface)
    ground_windows: int = 7  # the median of this many recent pairs' estimates
    # images coarser than this (pixels per degree of the panorama, or of a pinhole's
    # width) give no ground scale: 512 x 256 panoramas (1.4) found enough ground points
    # in 3 of 15 rendered pairs, and those steps were 0.3 of the true ones
    ground_min_px_per_deg: float = 2.5
    max_skip: int = 3  # frames a failed pair may keep the older reference
    view_yaws_deg: tuple[float, ...] = (0.0, 120.0, -120.0)  # panorama crops, tried in order
    # the coarse turn checked against the one 180 deg from it on the forward crops' inliers
    # (``VisualOdometry._reverse_check``): the other wins with this many times the inliers
    reverse_turn_check: bool = True
    reverse_inlier_ratio: float = 1.5
    # the camera travels forward (a vehicle, a walker facing ahead): a translation pointing
    # backwards is the sign ambiguity of a far-field view, flipped; False for free motion
    forward_motion: bool = True
    # CLAHE on the grey image: on, off, or auto (frames whose p1-p99 range is below 100
    # grey levels: night, fog; measured to help there and to cost turns on clean frames)
    equalize: str = "auto"

    def __post_init__(self) -> None:
        for name in ("hfov_deg", "ground_hfov_deg"):
            v = getattr(self, name)
            if not 10.0 <= v <= 150.0:
                raise ConfigError(f"VO {name} must be in [10, 150], got {v}")
        if not -80.0 <= self.ground_pitch_deg <= 0.0:
            raise ConfigError(
                f"VO ground_pitch_deg must be in [-80, 0] (down), got {self.ground_pitch_deg}"
            )
        if self.equalize not in ("auto", "on", "off"):
            raise ConfigError(f"VO equalize must be auto, on or off, got {self.equalize!r}")
        if self.width < 64 or self.min_inliers < 8 or self.scale_window < 2 or self.max_skip < 1:
            raise ConfigError(
                "VO needs width >= 64, min_inliers >= 8, scale_window >= 2, max_skip >= 1"
            )
        check(
            self,
            positive=("corner_quality", "max_fb_error_px", "ransac_px", "default_step_m",
                      "reverse_inlier_ratio"),
            non_negative=("min_distance_px", "min_parallax_px", "ground_min_parallax_deg"),
            fraction=("corner_quality", "ground_quantile"),  # qualityLevel: of the best's
            # fewer corners than inliers needed: no pair could ever give an increment
            at_least={"max_corners": self.min_inliers, "scale_windows": 1,
                      "ground_min_points": 3, "ground_windows": 1},
        )  # fmt: skip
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
    scale_source: str  # gps | ground | given (the caller's step_m) | prior (default_step_m)
    covariance: F64  # [3 x 3] over (forward m, left m, dyaw deg)

    @property
    def scale_from_gps(self) -> bool:
        return self.scale_source == "gps"


@dataclass(frozen=True)
class _Motion:
    """A pair's relative motion: ``relative_motion``'s result with its geometry."""

    dyaw_deg: float
    direction: F64  # unit direction of travel [forward, left] (the crop's frame)
    inliers: int
    R: F64  # [3 x 3] X_b = R X_a + t (camera frames: x right, y down, z forward)
    t: F64  # [3] unit
    pa: F64  # [N x 2] inlier pixels in view a, and in view b
    pb: F64


@dataclass
class _Prev:
    """A frame as VO keeps it; as the reference, the last frame an increment was measured
    to (or the first)."""

    grey: NDArray[np.uint8]  # the forward view
    K: F64
    pano: NDArray[np.uint8] | None = None  # grey panorama (equirectangular frames)
    age: int = 0  # frames since it, as the reference
    source_px_per_deg: float = math.inf  # a pinhole frame's own pixels per degree


class VisualOdometry:
    """Feed frames in order with :meth:`step`; each returns the frame's odometry pose
    (the first frame: the origin), or None when its pair gave no increment."""

    def __init__(
        self, config: VoConfig | None = None, camera_height_m: float | None = None
    ) -> None:
        self.cfg = config or VoConfig()
        h = camera_height_m
        self.camera_height_m = float(h) if h is not None and math.isfinite(h) and h > 0 else None
        self._ground_steps: deque[float] = deque(maxlen=self.cfg.ground_windows)
        self.stats: Counter[str] = Counter()  # increments, and why a pair gave none
        self.scale_stats: Counter[str] = Counter()  # where the increments' scale came from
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
        fx = float(np.asarray(cam.K, np.float64)[0, 0])
        hfov = math.degrees(2.0 * math.atan(cam.width / (2.0 * fx)))
        return _Prev(img, K, source_px_per_deg=cam.width / hfov)

    def _crop(
        self, pano: NDArray[np.uint8], yaw_deg: float, turn_deg: float = 0.0, ground: bool = False
    ) -> tuple[NDArray[np.uint8], F64]:
        """The pinhole crop of a grey panorama looking ``yaw_deg`` (clockwise) off its
        heading, after turning the panorama by ``turn_deg`` (a column roll, to the
        nearest column: the remap tables stay those of the few fixed ``yaw_deg``);
        ``ground``: the ground crop (``ground_hfov_deg``, pitched ``ground_pitch_deg``)."""
        c = self.cfg
        if turn_deg:
            pano = np.roll(pano, -round(turn_deg * pano.shape[1] / 360.0), axis=1)
        hfov, pitch = (c.ground_hfov_deg, c.ground_pitch_deg) if ground else (c.hfov_deg, 0.0)
        img, K = pinhole_from_equirect(pano, (c.width, c.width * 3 // 4), hfov, yaw_deg, pitch)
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
        m = self._motion(a, b, K)
        return m if isinstance(m, str) else (m.dyaw_deg, m.direction, m.inliers)

    def _track(
        self, a: NDArray[np.uint8], b: NDArray[np.uint8], max_corners: int, min_corners: int
    ) -> tuple[F64, F64] | None:
        """Corners of ``a`` tracked into ``b`` and back (forward-backward error below
        ``max_fb_error_px``): their pixels in both, or None (fewer than ``min_corners``)."""
        c = self.cfg
        pa = cv2.goodFeaturesToTrack(a, max_corners, c.corner_quality, c.min_distance_px)
        if pa is None or len(pa) < min_corners:
            return None
        pb, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pa, None, winSize=(21, 21), maxLevel=3)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, pb, None, winSize=(21, 21), maxLevel=3)
        fb = np.linalg.norm((back - pa).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < c.max_fb_error_px)
        return pa.reshape(-1, 2)[ok].astype(np.float64), pb.reshape(-1, 2)[ok].astype(np.float64)

    def _motion(self, a: NDArray[np.uint8], b: NDArray[np.uint8], K: F64) -> _Motion | str:
        c = self.cfg
        tracks = self._track(a, b, c.max_corners, c.min_inliers)
        if tracks is None:
            return "too few features"
        pa, pb = tracks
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
        t_unit = np.asarray(t, np.float64).ravel()
        t_unit /= float(np.linalg.norm(t_unit))
        rot = np.asarray(R, np.float64)
        return _Motion(dyaw, np.array([fwd, left]) / norm, int(n), rot, t_unit, pa[inl], pb[inl])

    def _pair(
        self, prev: _Prev, cur: _Prev
    ) -> tuple[tuple[float, F64, int] | str, float, _Motion | None]:
        """The relative motion of a pair (or why there is none: the forward view's
        reason), the coarse (panorama) turn, and the forward view's geometry (None when a
        side crop gave the motion). A panorama: the second frame looks where
        the first looked (the turn from phase correlation), so features stay in view
        through any turn; when the forward crops give nothing (a wall, a blank sky), the
        side crops of the SUM split are tried in turn (``view_yaws_deg``), the direction
        of travel of the first that works turned into the body frame."""
        if prev.pano is None or cur.pano is None:
            m = self._motion(prev.grey, cur.grey, cur.K)
            if isinstance(m, str):
                return m, 0.0, None
            return self._forward((m.dyaw_deg, m.direction, m.inliers)), 0.0, m
        w = cur.pano.shape[1]  # the turn to the nearest column: the one the crops apply
        coarse = round(self.panorama_yaw(prev.pano, cur.pano) * w / 360.0) * 360.0 / w
        coarse, forward = self._reverse_check(prev, cur, coarse)
        why = ""
        for yaw in self.cfg.view_yaws_deg:
            if yaw == 0.0 and forward is not None:
                m = forward
            else:
                a = prev.grey if yaw == 0.0 else self._crop(prev.pano, yaw)[0]
                b, K = (
                    (cur.grey, cur.K)
                    if yaw == coarse == 0.0
                    else self._crop(cur.pano, yaw, -coarse)
                )
                m = self._motion(a, b, K)
            if isinstance(m, str):
                why = why or m
                continue
            y = math.radians(yaw)  # the crop's axes in the body: forward, left
            f, left = m.direction
            body = np.array([f * math.cos(y) + left * math.sin(y),
                             -f * math.sin(y) + left * math.cos(y)])  # fmt: skip
            if yaw != 0.0:
                self.stats["side view used"] += 1
            rel = self._forward((m.dyaw_deg, body, m.inliers))
            return rel, coarse, m if yaw == 0.0 else None
        return why, coarse, None

    def _reverse_check(
        self, prev: _Prev, cur: _Prev, coarse: float
    ) -> tuple[float, _Motion | str | None]:
        """The coarse turn, or the turn 180 deg from it when the forward crops agree on
        that one by ``reverse_inlier_ratio`` times the inliers (``reverse_turn_check``):
        the horizon bands of a street look alike ahead and behind, and phase correlation
        can take one for the other (a rendered drive: -178 deg between two frames of a
        3-deg turn, the filter turned around with it; a walk that turned back: 0 for 159).
        Also the forward crops' motion at the chosen turn (None: not computed)."""
        c = self.cfg
        if not c.reverse_turn_check or prev.pano is None or cur.pano is None:
            return coarse, None
        w = cur.pano.shape[1]
        alt = round(((coarse + 360.0) % 360.0 - 180.0) * w / 360.0) * 360.0 / w
        b = cur.grey if coarse == 0.0 else self._crop(cur.pano, 0.0, -coarse)[0]
        m = self._motion(prev.grey, b, cur.K)
        m_alt = self._motion(prev.grey, self._crop(cur.pano, 0.0, -alt)[0], cur.K)
        n = 0 if isinstance(m, str) else m.inliers
        n_alt = 0 if isinstance(m_alt, str) else m_alt.inliers
        if n_alt >= c.min_inliers and n_alt > c.reverse_inlier_ratio * n:
            self.stats["turn reversed (the forward crops' inliers)"] += 1
            return alt, m_alt
        return coarse, m

    # ------------------------------------------------------------ ground scale

    def _ground_height(self, prev: _Prev, cur: _Prev, m: _Motion, coarse: float) -> float | None:
        """The camera's height over the ground in units of the pair's translation
        (docstring, 5.), or None (too few ground points). A panorama: corners of the
        ground crops, the second turned by the coarse turn as the forward crops are; a
        pinhole view: its own inlier tracks below the horizon (the camera taken as level)."""
        c = self.cfg
        if prev.pano is not None and cur.pano is not None:
            a, K = self._crop(prev.pano, 0.0, 0.0, ground=True)
            b, _ = self._crop(cur.pano, 0.0, -coarse, ground=True)
            tracks = self._track(a, b, c.max_corners, c.ground_min_points)
            if tracks is None:
                return None
            pitch = c.ground_pitch_deg
        else:
            tracks, K, pitch = (m.pa, m.pb), cur.K, 0.0
        ra, rb = (tilt_rays(_rays(p, K), pitch, 0.0) for p in tracks)
        return ground_height(ra, rb, m.R, m.t, c.ground_min_parallax_deg, c.ground_quantile,
                             c.ground_min_points)  # fmt: skip

    @property
    def ground_step_m(self) -> float | None:
        """The step (m per frame) the ground gives, the median of the recent pairs' once
        there are three (None: no camera height, or too few yet)."""
        g = self._ground_steps
        return float(np.median(g)) if len(g) >= 3 else None

    @property
    def has_ground_scale(self) -> bool:
        """Whether the ground gives the increments a scale."""
        return self.ground_step_m is not None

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
        rel, coarse, geometry = self._pair(prev, cur)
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
        if geometry is not None and self.camera_height_m is not None and self.cfg.ground_scale:
            px_per_deg = cur.source_px_per_deg if cur.pano is None else cur.pano.shape[1] / 360
            if px_per_deg < self.cfg.ground_min_px_per_deg:
                self.scale_stats["no ground: image too coarse"] += 1
            elif (units := self._ground_height(prev, cur, geometry, coarse)) is not None:
                self._ground_steps.append(self.camera_height_m / units / frames)
                self.scale_stats["ground measured"] += 1
            else:
                self.scale_stats["no ground: too few ground points"] += 1
        scale, from_gps = self._scale(gps)
        source = "gps" if from_gps else "prior"
        if not from_gps and self.ground_step_m is not None:
            scale, source = self.ground_step_m, "ground"
        if step_m is not None:
            scale, source = float(step_m), "given"
        scale *= frames
        inc = np.array([direction[0] * scale, direction[1] * scale, dyaw])
        sd_yaw = 0.05 + 2.0 / math.sqrt(inliers)  # deg
        sd_len = scale * (0.05 + {"gps": 0.0, "ground": 0.25}.get(source, 0.3))
        cov = np.diag([sd_len**2, (0.02 * scale + 0.05) ** 2, sd_yaw**2])
        self.last = VoIncrement(inc[0], inc[1], dyaw, inliers, source, cov)
        self.scale_stats[f"scaled by {source}"] += 1
        self.pose = compose(self.pose, inc)
        self.stats["increments"] += 1
        return self.pose.copy()


def _rays(px: F64, K: F64) -> F64:
    """Camera-frame rays ``[N x 3]`` (x right, y down, z forward) of pixels ``[N x 2]``."""
    return np.stack([(px[:, 0] - K[0, 2]) / K[0, 0], (px[:, 1] - K[1, 2]) / K[1, 1],
                     np.ones(len(px))], axis=1)  # fmt: skip


def ground_height(
    ra: F64, rb: F64, R: F64, t: F64,
    min_parallax_deg: float = 3.0, quantile: float = 0.65, min_points: int = 8,
) -> float | None:  # fmt: skip
    """The height of the ground under camera a in units of the translation ``t``: rays
    ``ra``, ``rb`` ``[N x 3]`` of tracked points in two gravity-aligned camera frames
    (x right, y down, z forward) with ``X_b = R X_a + t``, each triangulated (the depths
    along both rays that best close ``la R ra - lb rb = -t``); the points in front of both
    cameras, whose rays agree with their triangulation to 0.5 deg, with at least
    ``min_parallax_deg`` of parallax once the rotation is removed, and below the camera
    (y > 0), their heights' ``quantile`` (the ground is the lowest surface). None: fewer
    than ``min_points`` such points."""
    a = ra @ R.T  # R ra per row
    # the 2 x 2 normal equations of [a, -rb] [la, lb]^T = -t, solved per point
    aa, bb, ab = (a * a).sum(1), (rb * rb).sum(1), (a * rb).sum(1)
    at, bt = a @ t, rb @ t
    det = aa * bb - ab * ab
    with np.errstate(divide="ignore", invalid="ignore"):
        la = (-bb * at + ab * bt) / det
        lb = (aa * bt - ab * at) / det
        xa = la[:, None] * ra
        xb = xa @ R.T + t
        cos_fit = (xb * rb).sum(1) / (np.linalg.norm(xb, axis=1) * np.sqrt(bb))
        cos_par = ab / np.sqrt(aa * bb)
    ok = (
        (det > 1e-12) & (la > 0) & (lb > 0) & (xa[:, 1] > 0)
        & (cos_fit > math.cos(math.radians(0.5)))
        & (cos_par < math.cos(math.radians(min_parallax_deg)))
    )  # fmt: skip
    if int(ok.sum()) < min_points:
        return None
    return float(np.quantile(xa[ok, 1], quantile))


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
    vo = VisualOdometry(cfg, reader.meta.camera_height_m)
    with LogWriter(out, dataclasses.replace(reader.meta, extra=extra)) as w:
        for f in reader:
            f = dataclasses.replace(f, odom=vo.step(f))
            w.write(f, image_bytes=f.extra.get("image_bytes"),
                    image_format=f.extra.get("image_format"))  # fmt: skip
            if progress is not None:
                progress(1)
    return w.path, vo.stats
