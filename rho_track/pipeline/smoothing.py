"""What the GTSAM smoother gets from each frame, and the batch smoothing at the end.

Per frame ``SequentialEstimator`` keeps a ``FrameRecord``: the odometry increment (or,
without it, the filter's mean velocity over the interval), the GPS fix the gate passed,
the filter's estimate as the initial guess, and the measurement: a few modes of the
frame's volumes (``frame_modes``), their weights on one scale (the volumes'
log-evidence):

- the filter tile volume's top ``modes.top`` modes;
- its peak near the filter's estimate (``modes.local``; within 3 sigma, clamped to 2-8 m
  and 10-45 deg): the local evidence the filter followed, which a weak volume's global top
  modes miss (``bench/bench_faults.py``, the night cases);
- on frames whose fix failed the gate (the filter may be lost), the GPS tile's top
  ``modes.gps_tile`` modes, so a lost filter does not leave the smoother with only its own
  modes. Not on the other frames: there that tile's centre pull drags its modes toward a
  biased fix;
- each mode's covariance divided by its share of the volume's mass (``modes.min_mass``,
  at least 5 %): as a PDA filter weighs a measurement by its association probability, a
  bump with a tenth of the mass gives a tenth of the information. Without it the
  smoother took the small peaks that the local mode finds in a stretch of poor volumes
  at full weight: on the demo 19 frames in a row 1-1.8 m off with a 0.35 m sigma (85 %
  of the errors inside the 95 % ellipse; with it 93 %, and smoothed bench_faults numbers
  equal or better in every Helsinki case but no_odom's OR@5deg, 90.0 -> 87.5);
- optionally max-mixture's null hypothesis (``modes.null_mode``, Olson & Agarwal: the
  volume's mass outside its modes, as wide as the tile). Off by default: it keeps a flat
  volume's random modes from pulling the smoother where the odometry carries the track,
  but loses the filter's local evidence where it does not (bench_faults: better on clean
  sequences, worse at night and without odometry).

``smooth_records`` runs ``filters.smooth_batch`` over the records from the first one with
an estimate on: initialized from the filter (a relocalized stretch from the new filter's
estimates, dead reckoning where there is none), the odometry's scale factor a state of
the graph started at the final filter's estimate (VO errs by a scale that lasts the whole
sequence; ``SmootherConfig.odometry_scale``), no motion link across a relocalization
(``break_before``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from filters import Estimate, SmootherConfig, VolumeLikelihood, VolumeMode, smooth_batch
from filters.motion import SensorNoise
from rho_track.config import check
from rho_track.geo import compose

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ModesConfig:
    """The smoother's measurement of one frame (module docstring)."""

    top: int = 3  # the filter tile volume's top modes
    local: int = 1  # its peak near the filter's estimate
    gps_tile: int = 2  # the GPS tile's top modes, on frames whose fix failed the gate
    null_mode: bool = False  # max-mixture's null hypothesis
    temperature: float = 3.0  # of the volumes the modes come from
    # a mode's covariance divided by its share of the volume's mass (at least min_mass):
    # a bump with a tenth of the mass is a tenth of the information (0: off)
    min_mass: float = 0.05

    def __post_init__(self) -> None:
        check(self, at_least={"top": 1}, non_negative=("local", "gps_tile"),
              positive=("temperature",), fraction=("min_mass",))  # fmt: skip


@dataclass
class FrameRecord:
    """Per-frame inputs of the smoother."""

    timestamp_ns: int
    delta: F64 | None  # odometry from the previous frame
    motion: F64 | None  # without odometry: the filter's velocity over the same interval
    modes: list[VolumeMode]
    gps: tuple[F64, F64] | None
    initial: F64 | None
    per_frame: F64 | None = None
    break_before: bool = False  # the filter was relocalized: no motion link into this frame


def frame_modes(
    c: ModesConfig,
    lik: VolumeLikelihood | None,
    gps_lik: VolumeLikelihood | None,
    est: Estimate | None = None,
) -> list[VolumeMode]:
    """The filter tile's top modes, its peak near the filter's estimate ``est`` and, when
    the GPS tile ``gps_lik`` is another tile, that tile's top modes; their weights on one
    scale (``VolumeLikelihood.offset``), best first, duplicates (the same peak found
    twice) dropped."""
    near = None
    if est is not None and c.local > 0:
        sd_m = float(np.sqrt(max(np.linalg.eigvalsh(est.covariance[:2, :2]).max(), 0.0)))
        sd_deg = float(np.sqrt(max(est.covariance[2, 2], 0.0)))
        near = (est.pose, float(np.clip(3 * sd_m, 2.0, 8.0)),
                float(np.clip(3 * sd_deg, 10.0, 45.0)))  # fmt: skip
    sources: list[tuple[VolumeLikelihood | None, int, Any]] = [(lik, c.top, None)]
    if near is not None:
        sources.append((lik, c.local, near))
    if gps_lik is not lik:
        sources.append((gps_lik, c.gps_tile, None))
    out: list[VolumeMode] = []
    filter_mass = 0.0  # of the filter tile's volume in its modes
    tempered: dict[int, VolumeLikelihood] = {}  # each volume re-tempered once
    for lk, k, region in sources:
        if lk is None or k <= 0:
            continue
        ls = tempered.setdefault(id(lk), lk.with_temperature(c.temperature))
        for m in ls.modes(k, near=region):
            if any(np.array_equal(m.pose, o.pose) for o in out):
                continue
            share = float(np.exp(m.log_weight))
            if lk is lik:
                filter_mass += share
            cov = m.covariance / max(share, c.min_mass) if c.min_mass > 0 else m.covariance
            out.append(dataclasses.replace(m, covariance=cov, log_weight=m.log_weight + ls.offset))
    if c.null_mode and lik is not None and id(lik) in tempered:
        out.append(null_mode(tempered[id(lik)], max(1.0 - filter_mass, 1e-3), est))
    out.sort(key=lambda m: -m.log_weight)
    return out


def null_mode(ls: VolumeLikelihood, mass: float, est: Estimate | None) -> VolumeMode:
    """Max-mixture's null hypothesis: the (smoother-tempered) volume ``ls``'s ``mass``
    outside its modes, as a Gaussian as wide as the tile (a uniform's moments) at its
    centre. A flat volume, whose modes are noise, then weighs on the smoother no more than
    the tile itself says; a peaked one leaves the null little mass."""
    g = ls.grid
    w, h = g.width * g.resolution, g.height * g.resolution
    centre = g.pixel_to_world(np.array([(g.width - 1) / 2, (g.height - 1) / 2]))
    yaw = float(est.pose[2]) if est is not None else 0.0
    cov = np.diag([w * w / 12.0, h * h / 12.0, 360.0**2 / 12.0])
    pose = np.array([centre[0], centre[1], yaw])
    return VolumeMode(pose, cov, float(np.log(mass)) + ls.offset, float("-inf"))


def restart(records: list[FrameRecord], start: int, poses: dict[int, F64]) -> None:
    """The filter was relocalized from record ``start`` on: those records start from the
    new filter's estimates ``poses`` (else their per-frame poses), and no motion link
    joins them to the frames before."""
    for i in range(start, len(records)):
        r = records[i]
        p = poses.get(i, r.per_frame)
        if p is not None:
            r.initial = p
    if start < len(records):
        records[start].break_before = True


class Smoothed(NamedTuple):
    """The smoothed track of ``smooth_records``."""

    timestamps_ns: list[int]
    poses: F64  # [N x 3] (x_m, y_m, yaw_deg)
    covariances: F64  # [N x 3 x 3] marginal covariances, world (x_m, y_m, yaw_deg)
    odometry_scale: float  # the odometry's scale factor the links took (estimated or given)


def smooth_records(
    records: Sequence[FrameRecord],
    config: SmootherConfig,
    noise: SensorNoise,
    odometry_scale: float = 1.0,
) -> Smoothed | None:
    """Batch smoothing of ``records`` (module docstring) from the first record with an
    estimate on, or None (nothing to smooth); ``odometry_scale``: the filter's estimate of
    the odometry's scale factor (the smoother's start, ``SmootherConfig.odometry_scale``)."""
    first = next((i for i, r in enumerate(records) if r.initial is not None), None)
    if first is None:
        return None
    recs = records[first:]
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
    res = smooth_batch(
        np.stack(init), [r.delta for r in recs[1:]],
        [r.modes for r in recs], [r.gps for r in recs], config, covariances=True,
        motions=[r.motion for r in recs[1:]], breaks=[r.break_before for r in recs[1:]],
        noise=noise, times_s=np.array([r.timestamp_ns for r in recs], np.float64) * 1e-9,
        odometry_scale=odometry_scale,
    )  # fmt: skip
    assert res.covariances is not None
    return Smoothed([r.timestamp_ns for r in recs], res.poses, res.covariances,
                    res.odometry_scale)  # fmt: skip
