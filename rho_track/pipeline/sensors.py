"""One frame's sensors as the sequential layer uses them: the GPS fix, the odometry
increment, the time step and, without odometry, the speed and course of the accepted
fixes (``filters.gps_motion``).

A fix is used when it is finite; without a usable covariance (not finite, or not
positive definite) it gets ``gps_sigma_m``. A fix an earlier frame already used (GPS
slower than the camera: the same fix timestamp) is not *fresh*: the filter and the
smoother take each fix once. The odometry increment is ``between(odom[i-1], odom[i])``;
a frame without finite odometry has none, and the next frame's increment starts again
from it. An increment of visual odometry without a scale (``extra["odom_unscaled"]``,
no GPS yet) is no odometry to the filters and the smoother; the whole-map search takes
its direction and turn (``unscaled``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from filters.gps_motion import GpsMotion, GpsMotionConfig
from rho_track.geo import between
from sequences.frame import Frame

F64 = NDArray[np.float64]
Fix = tuple[F64, F64]  # (xy [2], covariance [2 x 2]), ENU metres


@dataclass(frozen=True)
class FrameSensors:
    """One frame's sensors, as ``SequentialEstimator.step`` uses them."""

    t: int  # timestamp, ns
    gps: Fix | None  # the frame's fix, if usable
    fresh_gps: Fix | None  # ... and not one an earlier frame already used
    fix_t: int | None  # the fix's own timestamp, ns
    delta: F64 | None  # odometry increment from the previous frame
    unscaled: F64 | None  # VO without a scale: an increment of unknown length (delta None)
    has_odometry: bool  # this frame has usable, scaled odometry (the filter tempers by it)
    dt: float | None  # s since the previous frame
    speed: tuple[float, float] | None  # without odometry: GPS speed (m/s, sd)
    course: tuple[float, float] | None  # without odometry: GPS course (deg, sd)


@dataclass
class SensorReader:
    """Reads frame after frame (module docstring); ``accept`` keeps a fix that passed the
    gate for the speed and course."""

    gps_sigma_m: float = 10.0
    use_gps: bool = True  # False: the log's fixes are ignored (counted ``gps_off``)
    gps_motion: GpsMotion = field(default_factory=lambda: GpsMotion(GpsMotionConfig()))
    prev_odom: F64 | None = None
    prev_t: int | None = None
    last_fix_t: int | None = None

    def read(self, frame: Frame, counts: Counter[str]) -> FrameSensors:
        gps = self._gps(frame, counts)
        delta, unscaled = self._delta(frame, counts), None
        if delta is not None and frame.extra.get("odom_unscaled", False):
            delta, unscaled = None, delta  # the filters move as without odometry
            counts["odometry_unscaled"] += 1
        t = frame.timestamp_ns
        dt = (t - self.prev_t) * 1e-9 if self.prev_t is not None and t > self.prev_t else None
        self.prev_t = t
        fresh_gps = gps if gps is not None and frame.gps is not None else None
        fix_t = frame.gps.timestamp_ns if frame.gps is not None else None
        if fresh_gps is not None:
            if self.last_fix_t == fix_t:
                fresh_gps = None
                counts["gps_reused"] += 1
            self.last_fix_t = fix_t
        speed = self.gps_motion.speed() if delta is None else None
        course = self.gps_motion.course(t, speed) if delta is None else None
        if course is not None:
            counts["gps_course"] += 1
        # _delta kept this frame's usable odometry (an unscaled increment is none)
        has_odom = self.prev_odom is not None and unscaled is None
        return FrameSensors(t, gps, fresh_gps, fix_t, delta, unscaled, has_odom, dt, speed, course)

    def accept(self, sensors: FrameSensors, fix: Fix) -> None:
        """A fix the gate passed: one more for the speed and course."""
        if sensors.fix_t is not None:
            self.gps_motion.accept(sensors.fix_t, *fix)

    def _gps(self, frame: Frame, counts: Counter[str]) -> Fix | None:
        g = frame.gps
        if g is not None and not self.use_gps:
            counts["gps_off"] += 1
            return None
        if g is None:
            counts["no_gps"] += 1
            return None
        xy = np.asarray(g.xy, np.float64)
        if not np.all(np.isfinite(xy)):
            counts["nan_fix"] += 1
            return None
        cov = np.asarray(g.covariance_enu, np.float64)[:2, :2]
        ok = np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 1e-6)
        if not ok:
            counts["gps_without_covariance"] += 1
            cov = np.eye(2) * self.gps_sigma_m**2
        return xy, cov

    def _delta(self, frame: Frame, counts: Counter[str]) -> F64 | None:
        odom = frame.odom
        d = None
        if odom is None or not np.all(np.isfinite(odom)):
            counts["no_odometry"] += 1
            odom = None
        elif self.prev_odom is not None:
            d = between(self.prev_odom, odom)
        self.prev_odom = odom
        return d
