"""Relocalization by image evidence: a second filter on the GPS tile, kept only if the
images say the first filter is lost.

The filter's tiles follow its own prediction, so a lost filter (kidnapped, locked on a
wrong place) never sees a volume of the true place. When ``after`` fresh GPS fixes in a
row fail the gate (``rho_track.pipeline.sequential``), a second filter (the *hypothesis*)
starts from the GPS tile's volume and the fix and runs beside the first on tiles around
its own prediction. Each frame adds both filters' log marginal likelihoods (``log_ml``, on
the volumes' unnormalized scores, which compare between tiles to about a nat) and the
hypothesis's lead over a uniform guess on its own tile. Its *margin* is its summed log_ml
minus the first filter's. The test decides from ``min_frames`` frames on, once the margin
reaches ``margin_nats`` or falls to ``-reject_nats``, and at the latest after ``frames``
frames. A fix that passes the gate again, or a frame without image, ends it undecided.

The hypothesis replaces the first filter only if all three rules hold:

1. **margin**: it leads by at least ``margin_nats``;
2. **fit drop**: the first filter explains its images worse than while the GPS agreed
   with it: its mean log_ml over the test lies at least ``fit_drop_nats`` below its level
   (the median of its log_ml on its last ``fit_window`` frames whose fix passed the gate).
   A filter that explains its images as well as before is not lost; the GPS is, and a
   look-alike street near the faulty fixes can score higher than the camera's own.
   Waived when the fixes *move* unlike the filter: a jumped or biased GPS moves as the
   camera does, only displaced, so the displacement of the fixes since the first
   rejected one of the streak matches the filter's own since then, and the offset
   cancels in the difference. Where that difference fails a chi-square test
   (``motion_chi2``, on ``after`` fixes in a row; covariance: both fixes' and both
   predictions', which overstates it where the GPS bias cancels) the filter's motion is
   wrong (turned around on a street that looks alike both ways, or on a wrong scale),
   which no GPS offset explains: a filter whose images fit a wrong place as well as the
   right one is still lost, and the images alone (rules 1 and 3) decide;
3. **contrast**: the hypothesis explains its tiles better than a uniform guess over them,
   by at least ``min_contrast_nats`` per frame. The unnormalized scores' level differs
   between places by several nats, so a featureless tile can lead a filter that follows a
   real but weak peak without having found anything.

The hypothesis starts with the first filter's odometry scale where that filter had
learned one (its particles' weighted mean and spread on its last frame whose fix passed
the gate, if the spread is at most ``inherit_scale_max_sd``, half the particle filter's
prior; widened to ``inherit_scale_min_sd``): the scale is the odometry's, not the
place's, and a filter started on the prior runs ahead of or behind the camera on a
street whose images say little about the position along it (a spread as wide as the
prior is what the particles' selection left, not a measurement).

A first filter whose tile is off the map has no image evidence; it is credited a uniform
guess over the hypothesis's tile, so a filter that drove off the map loses. On pinhole
frames every threshold is multiplied by ``VolumeMatcher.evidence_scale`` (the panorama
temperature over the pinhole one): their tempered log-likelihoods differ by that much
less for the same evidence. ``bench/bench_faults.py`` measures the rules on GPS jumps
(the hypothesis must lose) and kidnappings (it must win).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from filters import Estimate, VolumeLikelihood
from filters.trackers import Tracker
from rho_track.config import check
from rho_track.errors import ConfigError

F64 = NDArray[np.float64]
Motion = tuple[F64 | None, float | None, tuple[float, float] | None]  # delta, dt, speed


@dataclass(frozen=True)
class RelocalizeConfig:
    after: int = 3  # gated-out fixes in a row before the GPS hypothesis is tried
    min_frames: int = 2  # the test decides after this many frames ...
    frames: int = 8  # ... and gives up (keeps the filter) after this many
    margin_nats: float = 3.0  # rule 1: the hypothesis wins by this much (0: never relocalize)
    reject_nats: float = 6.0  # ... and loses early below minus this much
    fit_drop_nats: float = 4.0  # rule 2 (0: off)
    fit_window: int = 10  # agreeing frames the first filter's level is taken over
    min_contrast_nats: float = 1.0  # rule 3 (0: off)
    motion_chi2: float = 13.8  # rule 2 waived when the fixes move unlike the filter (0: never)
    inherit_scale: bool = True  # the hypothesis takes the first filter's odometry scale ...
    inherit_scale_max_sd: float = 0.025  # ... when its belief was this narrow (prior: 0.05) ...
    inherit_scale_min_sd: float = 0.01  # ... on its last agreeing frame, widened to this

    def __post_init__(self) -> None:
        check(
            self,
            at_least={"after": 1, "min_frames": 1, "fit_window": 1},
            non_negative=(
                "margin_nats",
                "reject_nats",
                "fit_drop_nats",
                "min_contrast_nats",
                "motion_chi2",
                "inherit_scale_max_sd",
                "inherit_scale_min_sd",
            ),
        )
        if self.frames < self.min_frames:
            raise ConfigError(
                f"RelocalizeConfig.frames ({self.frames}) must be >= min_frames ({self.min_frames})"
            )


@dataclass
class GpsHypothesis:
    """A second filter started on the GPS tile while the fixes disagree with the first."""

    tracker: Tracker
    start: int = 0  # record index of the first rejected fix of the streak
    main_level: float | None = None  # the first filter's log_ml while the GPS agreed
    frames: int = 0  # frames with image evidence for both
    log_ml: float = 0.0  # its summed log marginal likelihood
    main_log_ml: float = 0.0  # the first filter's over the same frames
    contrast: float = 0.0  # its log_ml above a uniform guess over its tiles, summed
    poses: dict[int, F64] = field(default_factory=dict)  # record index -> its estimate


@dataclass(frozen=True)
class Switch:
    """The hypothesis won: the new filter, and its estimates of the test's frames."""

    tracker: Tracker
    start: int
    poses: dict[int, F64]
    lead_nats: float
    frames: int


def verdict(
    h: GpsHypothesis, c: RelocalizeConfig, scale: float, last: bool, moved_unlike: bool = False
) -> str | None:
    """``relocalize``, ``rejected``, ``rejected_fit``, ``rejected_flat``, or None (not yet
    decided); ``last``: the test's frames are used up. ``scale`` multiplies every
    threshold (pinhole frames: ``VolumeMatcher.evidence_scale``); ``moved_unlike``: the
    fixes move unlike the first filter (rule 2 is waived)."""
    margin = h.log_ml - h.main_log_ml
    win, lose = scale * c.margin_nats, scale * c.reject_nats
    decided = h.frames >= c.min_frames and (margin >= win or margin <= -lose)
    if not decided and not last:
        return None
    if margin < win:
        return "rejected"
    still_fits = (
        not moved_unlike
        and c.fit_drop_nats > 0
        and h.main_level is not None
        and h.main_level - h.main_log_ml / h.frames < scale * c.fit_drop_nats
    )
    if still_fits:
        return "rejected_fit"
    if c.min_contrast_nats > 0 and h.contrast / h.frames < scale * c.min_contrast_nats:
        return "rejected_flat"
    return "relocalize"


@dataclass
class Relocalizer:
    """The GPS hypothesis of one sequence: when to start it, its test, its verdict.
    ``gated`` counts consecutive fresh fixes the gate rejected; ``fits`` keeps the first
    filter's log_ml on frames whose fix passed the gate (its level, rule 2); ``anchor``
    is the first rejected fix since the last that passed, with the prediction it was
    gated against, and ``unlike`` counts the rejected fixes in a row since whose
    displacement from it the filter's does not explain (rule 2's waiver); ``scale`` is
    the first filter's odometry scale belief (mean, sd) on its last agreeing frame."""

    config: RelocalizeConfig = field(default_factory=RelocalizeConfig)
    gated: int = 0
    fits: list[float] = field(default_factory=list)
    hypothesis: GpsHypothesis | None = None
    anchor: tuple[F64, F64, Estimate] | None = None
    unlike: int = 0
    scale: tuple[float, float] | None = None

    def gate(self, passed: bool, fix: tuple[F64, F64], prediction: Estimate) -> None:
        """A fresh fix (position, covariance) passed the gate against ``prediction``, or
        did not."""
        self.gated = 0 if passed else self.gated + 1
        if passed:
            self.anchor, self.unlike = None, 0
        elif self.anchor is None:
            self.anchor = (np.asarray(fix[0], np.float64)[:2], np.asarray(fix[1])[:2, :2],
                           prediction)  # fmt: skip
        else:
            nis = displacement_nis(self.anchor, fix, prediction)
            self.unlike = self.unlike + 1 if nis > self.config.motion_chi2 > 0 else 0

    def agreed(self, log_ml: float, scale: tuple[float, float] | None = None) -> None:
        """The first filter's evidence on a frame whose fix passed the gate, and its
        odometry scale belief (``ParticleFilter.odometry_scale_belief``) there."""
        self.fits = [*self.fits, log_ml][-self.config.fit_window :]
        if scale is not None:
            self.scale = scale

    def step(
        self,
        main: Tracker,
        spawn: Callable[[], Tracker],
        record: int,
        has_image: bool,
        fix: tuple[F64, F64] | None,
        gps_lik: VolumeLikelihood | None,
        motion: Motion,
        likelihood_around: Callable[[Estimate], VolumeLikelihood | None],
        scale: float,
        counts: Counter[str],
    ) -> Switch | None:
        """One frame (record index ``record``): start the hypothesis, or advance its test
        (``likelihood_around``: the volume on the tile around a prediction); ``counts``
        receives its events. Returns the ``Switch`` when the hypothesis wins."""
        c, h = self.config, self.hypothesis
        if c.margin_nats <= 0:
            return None
        if h is not None and (self.gated == 0 or not has_image):
            self.hypothesis = None  # the GPS agrees again (or no image): nothing to decide
            return None
        if h is None:
            if self.gated >= c.after and gps_lik is not None and fix is not None:
                self._start(spawn(), record, fix, gps_lik, motion[2])
                counts["gps_hypotheses"] += 1
            return None
        delta, dt, speed = motion
        lk = likelihood_around(h.tracker.predict(delta, dt, speed))
        h.poses[record] = h.tracker.update(lk, None, None).pose.copy()
        if lk is None or h.tracker.log_ml is None:
            return None  # no image evidence for the hypothesis on this frame
        h.frames += 1
        h.log_ml += h.tracker.log_ml
        h.contrast += h.tracker.log_ml - lk.uniform_log_ml
        h.main_log_ml += main.log_ml if main.log_ml is not None else lk.uniform_log_ml
        unlike = self.unlike >= c.after
        v = verdict(h, c, scale, last=h.frames >= c.frames, moved_unlike=unlike)
        if v is None:
            return None
        self.hypothesis = None
        self.gated = 0  # test again only after `after` more rejected fixes
        if v != "relocalize":
            counts["gps_hypotheses_rejected"] += 1
            counts["gps_hypotheses_rejected_fit"] += v == "rejected_fit"
            counts["gps_hypotheses_rejected_flat"] += v == "rejected_flat"
            return None
        if unlike and verdict(h, c, scale, last=True) == "rejected_fit":
            counts["relocalized_fit_waived"] += 1  # rule 2 alone would have kept it
        self.fits, self.anchor, self.unlike = [], None, 0
        counts["relocalized"] += 1
        return Switch(h.tracker, h.start, h.poses, h.log_ml - h.main_log_ml, h.frames)

    def _start(
        self,
        new: Tracker,
        record: int,
        fix: tuple[F64, F64],
        gps_lik: VolumeLikelihood,
        speed: tuple[float, float] | None,
    ) -> None:
        new.initialize(gps_lik, fix[0], fix[1], speed[0] if speed is not None else None)
        c = self.config
        if c.inherit_scale and self.scale is not None and self.scale[1] <= c.inherit_scale_max_sd:
            mean, sd = self.scale  # the odometry's scale is the sensor's, not the place's
            new.adopt_odometry_scale(mean, max(sd, c.inherit_scale_min_sd))
        first = new.update(gps_lik, fix[0], fix[1])
        level = float(np.median(self.fits)) if self.fits else None
        h = GpsHypothesis(new, start=max(record - self.gated + 1, 0), main_level=level)
        h.poses[record] = first.pose.copy()
        self.hypothesis = h


def displacement_nis(
    anchor: tuple[F64, F64, Estimate], fix: tuple[F64, F64], prediction: Estimate
) -> float:
    """Normalized squared difference between the fixes' displacement since ``anchor``'s
    fix and the predictions' since its prediction: an offset common to both fixes (a GPS
    jump, a bias) cancels. Covariance: both fixes' plus both predictions' (an upper
    bound: their errors correlate)."""
    a_xy, a_cov, a_pred = anchor
    d = (np.asarray(fix[0], np.float64)[:2] - a_xy) - (prediction.pose[:2] - a_pred.pose[:2])
    s = (np.asarray(fix[1], np.float64)[:2, :2] + a_cov + prediction.covariance[:2, :2]
         + a_pred.covariance[:2, :2])  # fmt: skip
    return float(d @ np.linalg.solve(s, d))
