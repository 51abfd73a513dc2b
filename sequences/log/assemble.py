"""Streaming assembly of frames from time-ordered messages of several topics.

Images define frames. The other topics may come at other rates; each frame at time ``t``
takes, within ``max_gap_ns`` of ``t``:

- odometry and ground truth (``interp``): the sample at exactly ``t`` if there is one, else
  the linear interpolation of the samples just before and just after ``t`` (x, y linearly,
  yaw along the shorter arc); if only one of them is within the gap, that one; else None.
- GPS (``nearest``): the fix nearest in time (the earlier one on a tie), not interpolated,
  since a fix is a measurement with its own timestamp and covariance; else None.
- calibration (``latest``): the latest calibration at or before ``t`` (at any age), else
  the first one after ``t`` within the gap.

Memory stays bounded: a frame is emitted as soon as every topic has a sample at or after
``t``, or the stream has moved more than ``max_gap_ns`` past ``t`` (so a topic that stops
cannot make images pile up), and samples that no later frame can use are dropped.
Samples with NaN values or with a timestamp not after the previous one of their topic are
skipped and counted, as are images whose timestamp is not after the previous image's.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from rho_track.geo import wrap_yaw, yaw_difference
from sequences.log.schema import AuxMsg, CalibrationMsg, FixMsg, ImageMsg, PoseMsg

Sampling = Literal["interp", "nearest", "latest"]  # how a role is sampled at a frame
ROLE_SAMPLING: dict[str, Sampling] = {
    "odom": "interp",
    "ground_truth": "interp",
    "gps": "nearest",
    "calibration": "latest",
}


@dataclass
class Assembled:
    """One image with the samples of the other topics that belong to it."""

    image: ImageMsg
    calibration: CalibrationMsg | None
    gps: FixMsg | None
    odom: NDArray[np.float64] | None  # [3] Pose2
    ground_truth: NDArray[np.float64] | None  # [3] Pose2


@dataclass
class AssembleStats:
    images: int = 0
    non_monotonic_images: int = 0
    skipped: Counter[str] = field(default_factory=Counter)  # "<role>: <reason>" -> count
    missing: Counter[str] = field(default_factory=Counter)  # role -> frames without a sample


def interpolate_pose(
    t: int, t0: int, p0: NDArray[np.float64], t1: int, p1: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Pose2 at ``t`` between ``(t0, p0)`` and ``(t1, p1)``, yaw along the shorter arc."""
    if t1 == t0:
        return p0.copy()
    w = (t - t0) / (t1 - t0)
    xy = p0[:2] + w * (p1[:2] - p0[:2])
    yaw = float(wrap_yaw(p0[2] + w * float(yaw_difference(p1[2], p0[2]))))
    return np.array([xy[0], xy[1], yaw], np.float64)


def _finite(m: AuxMsg) -> bool:
    if isinstance(m, PoseMsg):
        return bool(np.all(np.isfinite(m.pose)))
    if isinstance(m, FixMsg):
        return bool(np.isfinite(m.lat) and np.isfinite(m.lon))
    return bool(np.all(np.isfinite(m.K)))


class FrameAssembler:
    """Push messages in (roughly) time order with :meth:`push`; it returns the frames that
    became complete. Call :meth:`finish` at the end of the stream for the rest."""

    def __init__(self, aux_roles: set[str], max_gap_ns: int = 1_000_000_000) -> None:
        self.max_gap_ns = int(max_gap_ns)
        self._aux: dict[str, deque[AuxMsg]] = {r: deque() for r in aux_roles}
        self._pending: deque[ImageMsg] = deque()
        self._frontier: int | None = None
        self._last_image_t: int | None = None
        self.stats = AssembleStats()

    def push(self, role: str, msg: ImageMsg | AuxMsg) -> list[Assembled]:
        t = msg.timestamp_ns
        if isinstance(msg, ImageMsg):
            if self._last_image_t is not None and t <= self._last_image_t:
                self.stats.non_monotonic_images += 1
                return self._drain(final=False)
            self._last_image_t = t
            self._pending.append(msg)
        else:
            q = self._aux.setdefault(role, deque())
            if not _finite(msg):
                self.stats.skipped[f"{role}: NaN values"] += 1
                return self._drain(final=False)
            if q and t <= q[-1].timestamp_ns:
                self.stats.skipped[f"{role}: non-monotonic timestamp"] += 1
                return self._drain(final=False)
            q.append(msg)
        self._frontier = t if self._frontier is None else max(self._frontier, t)
        return self._drain(final=False)

    def finish(self) -> list[Assembled]:
        return self._drain(final=True)

    # ------------------------------------------------------------ internals

    def _ready(self, t: int) -> bool:
        assert self._frontier is not None
        if self._frontier > t + self.max_gap_ns:
            return True
        return all(q and q[-1].timestamp_ns >= t for q in self._aux.values())

    def _drain(self, final: bool) -> list[Assembled]:
        out: list[Assembled] = []
        while self._pending and (final or self._ready(self._pending[0].timestamp_ns)):
            image = self._pending.popleft()
            out.append(self._resolve(image))
            self._prune(image.timestamp_ns)
        return out

    def _prune(self, t: int) -> None:
        # Later frames have times > t: a sample is useless once the next one is <= t.
        for q in self._aux.values():
            while len(q) >= 2 and q[1].timestamp_ns <= t:
                q.popleft()

    def _bracket(self, role: str, t: int) -> tuple[AuxMsg | None, AuxMsg | None]:
        prev = nxt = None
        for m in self._aux.get(role, ()):
            if m.timestamp_ns <= t:
                prev = m
            else:
                nxt = m
                break
        if prev is not None and prev.timestamp_ns == t:
            nxt = prev
        return prev, nxt

    def _select(self, role: str, t: int) -> AuxMsg | NDArray[np.float64] | None:
        prev, nxt = self._bracket(role, t)
        gap = self.max_gap_ns
        p_ok = prev is not None and t - prev.timestamp_ns <= gap
        n_ok = nxt is not None and nxt.timestamp_ns - t <= gap
        sampling = ROLE_SAMPLING[role]
        if sampling == "latest":
            return prev if prev is not None else (nxt if n_ok else None)
        if sampling == "nearest":
            if p_ok and n_ok:
                assert prev is not None and nxt is not None
                return prev if t - prev.timestamp_ns <= nxt.timestamp_ns - t else nxt
            return prev if p_ok else (nxt if n_ok else None)
        if p_ok and n_ok:
            assert isinstance(prev, PoseMsg) and isinstance(nxt, PoseMsg)
            if prev is nxt:
                return prev.pose.copy()
            return interpolate_pose(t, prev.timestamp_ns, prev.pose, nxt.timestamp_ns, nxt.pose)
        one = prev if p_ok else (nxt if n_ok else None)
        return one.pose.copy() if isinstance(one, PoseMsg) else None

    def _resolve(self, image: ImageMsg) -> Assembled:
        t = image.timestamp_ns
        self.stats.images += 1
        got = {role: self._select(role, t) for role in self._aux}
        for role, v in got.items():
            if v is None:
                self.stats.missing[role] += 1
        calib, gps = got.get("calibration"), got.get("gps")
        odom, gt = got.get("odom"), got.get("ground_truth")
        return Assembled(
            image=image,
            calibration=calib if isinstance(calib, CalibrationMsg) else None,
            gps=gps if isinstance(gps, FixMsg) else None,
            odom=odom if isinstance(odom, np.ndarray) else None,
            ground_truth=gt if isinstance(gt, np.ndarray) else None,
        )
