"""Speed and direction of travel from the last accepted GPS fixes, for frames without
odometry: the particle filter takes them as soft measurements on its hypotheses' speeds
and headings (``ParticleFilter.predict(..., speed, course)``,
``filters.course_log_likelihood``).

Only fixes the caller accepted (the GPS gate passed them) enter, so a GPS jump is no
speed and no course. The speed is a straight-line fit over the window (the slowly varying
GPS bias cancels); the course is the window's direction of travel, given only when the
fixes span enough distance, are recent, and the window's two halves agree (on a turn the
window's mean direction is no heading; measured: widening the sd by the turn instead cost
bavaria's no-odometry walk 12 points of filtered PR@5m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rho_track.config import check
from rho_track.geo import yaw_difference

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class GpsMotionConfig:
    window: int = 6  # accepted fixes the speed and course are measured over
    max_speed_mps: float = 40.0  # GPS displacements faster than this are no hint
    course: bool = True  # their direction is a soft heading measurement
    course_min_travel_m: float = 10.0  # ... once they span this distance
    course_min_sd_deg: float = 15.0
    course_max_turn_deg: float = 30.0  # ... and the window's halves agree to this
    course_max_sd_deg: float = 45.0  # ... and is no vaguer than this (fix noise)
    course_max_age_s: float = 10.0  # ... and its newest fix is this recent

    def __post_init__(self) -> None:
        check(
            self,
            at_least={"window": 2},
            positive=("max_speed_mps", "course_min_sd_deg", "course_max_sd_deg",
                      "course_max_age_s"),
            non_negative=("course_min_travel_m", "course_max_turn_deg"),
        )  # fmt: skip


class GpsMotion:
    """The window of accepted fixes and what it says about the camera's motion."""

    def __init__(self, config: GpsMotionConfig | None = None) -> None:
        self.config = config or GpsMotionConfig()
        self._fixes: list[tuple[int, F64, float]] = []  # (t_ns, xy, sd_m)

    def accept(self, t_ns: int, xy: F64, cov: F64) -> None:
        """Keep a fix (``window`` of them)."""
        sd = float(np.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))
        self._fixes = [*self._fixes, (t_ns, xy, sd)][-self.config.window :]

    def speed(self) -> tuple[float, float] | None:
        """``(mean_mps, sd_mps)`` from the displacement over the window (a straight-line
        fit), its sd from the fixes' std over the time span; None with fewer than 2 fixes
        or faster than ``max_speed_mps``."""
        if len(self._fixes) < 2:
            return None
        ts = np.array([f[0] for f in self._fixes], np.float64) * 1e-9
        xy = np.stack([f[1] for f in self._fixes])
        span = float(ts[-1] - ts[0])
        if span <= 0:
            return None
        tc = ts - ts.mean()
        vel = (tc @ (xy - xy.mean(0))) / float(tc @ tc)
        v = float(np.hypot(*vel))
        sd = max(0.2, np.sqrt(2.0) * float(np.mean([f[2] for f in self._fixes])) / span)
        return (v, sd) if v <= self.config.max_speed_mps else None

    def course(self, t_ns: int, speed: tuple[float, float] | None) -> tuple[float, float] | None:
        """Direction of travel ``(compass_deg, sd_deg)`` at time ``t_ns`` given this
        frame's ``speed()`` (module docstring); its sd is the speed's sd over the speed
        (the fixes' noise), at least ``course_min_sd_deg``; None above
        ``course_max_sd_deg`` or when the window does not qualify."""
        c = self.config
        if not c.course or len(self._fixes) < 3:
            return None
        ts = np.array([f[0] for f in self._fixes], np.float64) * 1e-9
        if t_ns * 1e-9 - ts[-1] > c.course_max_age_s:
            return None
        xy = np.stack([f[1] for f in self._fixes])
        d = xy[-1] - xy[0]
        if float(np.hypot(*d)) < c.course_min_travel_m:
            return None
        mid = len(xy) // 2
        first, second = xy[mid] - xy[0], xy[-1] - xy[mid]
        courses = np.degrees(np.arctan2([first[0], second[0], d[0]], [first[1], second[1], d[1]]))
        if abs(float(yaw_difference(courses[0], courses[1]))) > c.course_max_turn_deg:
            return None  # a turn: the window's mean direction is no heading
        if speed is None or speed[0] <= 0:
            return None
        sd = float(np.degrees(np.arctan2(speed[1], speed[0])))  # the fixes' noise
        if sd > c.course_max_sd_deg:
            return None
        return float(courses[2]) % 360.0, max(c.course_min_sd_deg, sd)
