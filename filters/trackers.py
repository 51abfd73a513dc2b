"""The online estimators ``localize`` drives (``Tracker``: either of them; both take the
same calls).

- ``particle``: ``filters.ParticleFilter`` itself (the default).
- ``grid``: ``filters.GridFilter`` on a window that follows the estimate. The exact
  histogram filter needs a bounded region; here it is a square of ``window_half_m`` around
  the current estimate on a lattice fixed in the world, re-centred (an exact integer-cell
  shift of the belief, new cells at the belief's minimum) whenever the estimate moves more
  than a quarter of the window from its centre. It costs O(K H W) per frame (~1M cells),
  so it is the reference, not the fast path.

Both take the odometry increment, or None and the time step (constant velocity: the
particle filter's per-particle velocities; the grid filter's increment between its last
two estimates, scaled to the time step, with inflated noise), and return an ``Estimate``
(pose ``[3] (x_m, y_m, yaw_deg)`` and its ``[3 x 3]`` covariance). ``log_ml`` is the log
marginal likelihood of the last update on the volume's unnormalized score (None when the
update had no volume): two trackers on different tiles are compared through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from filters.estimates import Estimate
from filters.grid import GridFilter, GridFilterConfig
from filters.likelihood import VolumeLikelihood
from filters.motion import (
    SensorNoise,
    course_log_likelihood,
    heading_log_prior,
    scaled_noise,
    yaw_bin,
)
from filters.particle import ParticleFilter, ParticleFilterConfig
from rho_track.config import check
from rho_track.geo import between
from rho_track.osm.raster import RasterGrid

F64 = NDArray[np.float64]


def _window(centre: ArrayLike, half_m: float, res: float) -> RasterGrid:
    """A square region on the world lattice of spacing ``res`` around ``centre``."""
    c = np.asarray(centre, np.float64)
    n = round(2 * half_m / res)
    x0 = (np.round(c[0] / res) - n // 2) * res
    y0 = (np.round(c[1] / res) + n // 2) * res
    return RasterGrid(float(x0), float(y0), res, n, n)


@dataclass(frozen=True)
class GridTrackerConfig:
    window_half_m: float = 32.0  # half-size of the window the belief lives on
    resolution_m: float = 0.5  # its cells
    filter: GridFilterConfig = field(default_factory=GridFilterConfig)

    def __post_init__(self) -> None:
        check(self, positive=("window_half_m", "resolution_m"))


class GridTracker:
    """``filters.GridFilter`` on a window following the estimate (module docstring)."""

    def __init__(
        self, config: GridTrackerConfig = GridTrackerConfig(), noise: SensorNoise | None = None
    ) -> None:
        self.noise = noise or SensorNoise()
        self.half = config.window_half_m
        self.res = config.resolution_m
        self.cfg = config.filter
        self.gf: GridFilter | None = None
        self._rng = np.random.default_rng(0)
        self._history: list[tuple[F64, float]] = []  # the last two (estimate pose, dt_s)
        self._log_ml: float | None = None
        self._pending_dt = 1.0

    @property
    def initialized(self) -> bool:
        return self.gf is not None

    def initialize(
        self,
        likelihood: VolumeLikelihood | None,
        gps_xy: ArrayLike | None,
        gps_cov: ArrayLike | None,
        speed_hint_mps: float | None = None,
        poses: ArrayLike | None = None,
        heading_prior: ArrayLike | None = None,
    ) -> None:
        """The window around the GPS fix (or the volume's tile) with its Gaussian; with
        ``poses`` (samples of a belief, as ``ParticleFilter.initialize``) around their mean,
        the belief their histogram over the cells and yaw bins. ``heading_prior`` ``[K]``
        (as ``ParticleFilter.initialize``) weighs each yaw bin of the belief."""
        self._history = []
        p = None if poses is None else np.asarray(poses, np.float64).reshape(-1, 3)
        if p is not None:
            centre = p[:, :2].mean(axis=0)
        elif gps_xy is not None:
            centre = np.asarray(gps_xy, np.float64)
        else:
            assert likelihood is not None, "the grid filter needs a GPS fix or a volume"
            g = likelihood.grid
            centre = g.pixel_to_world(((g.width - 1) / 2, (g.height - 1) / 2))
        self.gf = GridFilter(_window(centre, self.half, self.res), self.cfg, self.noise.odometry)
        if p is None:
            self.gf.initialize(gps_xy, gps_cov)
            self._weigh_headings(heading_prior)
            return
        k, h, w = self.gf.log_belief.shape
        u, v = np.rint(self.gf.region.world_to_pixel(p[:, :2])).astype(int).T
        kk = yaw_bin(p[:, 2], k)
        on = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        counts = np.zeros((k, h, w))
        np.add.at(counts, (kk[on], v[on], u[on]), 1.0)
        self.gf.initialize()
        self.gf.update_log_likelihood(np.log(counts + 1e-6 * len(p)))
        self._weigh_headings(heading_prior)

    def _weigh_headings(self, prior: ArrayLike | None) -> None:
        if prior is None:
            return
        assert self.gf is not None
        k = self.gf.log_belief.shape[0]
        ll = heading_log_prior(np.arange(k) * 360.0 / k, prior)
        self.gf.update_log_likelihood(np.broadcast_to(ll[:, None, None], self.gf.log_belief.shape))

    def _recentre(self, est: Estimate) -> None:
        assert self.gf is not None
        old = self.gf.region
        cx, cy = old.pixel_to_world(((old.width - 1) / 2, (old.height - 1) / 2))
        if max(abs(est.pose[0] - cx), abs(est.pose[1] - cy)) < self.half / 4:
            return
        new = _window(est.pose[:2], self.half, self.res)
        du = round((new.x0 - old.x0) / self.res)
        dv = round((old.y0 - new.y0) / self.res)
        lb = self.gf.log_belief
        out = np.full_like(lb, float(lb.min()))
        h, w = lb.shape[1:]
        su0, sv0 = max(du, 0), max(dv, 0)
        su1, sv1 = min(du + new.width, w), min(dv + new.height, h)
        if su1 > su0 and sv1 > sv0:
            out[:, sv0 - dv : sv1 - dv, su0 - du : su1 - du] = lb[:, sv0:sv1, su0:su1]
        gf = GridFilter(new, self.cfg, self.noise.odometry)
        gf.log_belief = out - (out.max() + np.log(np.exp(out - out.max()).sum()))
        self.gf = gf

    def velocity_increment(self, dt_s: float) -> F64:
        """``[3]`` the increment between the last two estimates, scaled to ``dt_s``."""
        if len(self._history) < 2:
            return np.zeros(3)
        (p0, _), (p1, dt1) = self._history[-2:]
        return np.asarray(between(p0, p1) * (dt_s / max(dt1, 1e-3)))

    def odometry_scale(self) -> float:
        """The grid filter takes odometry at face value."""
        return 1.0

    def odometry_scale_belief(self) -> tuple[float, float]:
        return 1.0, 0.0

    def adopt_odometry_scale(self, mean: float, sd: float) -> None:
        """Nothing to adopt: the grid filter has no scale state."""

    def predict(
        self,
        delta: ArrayLike | None,
        dt_s: float | None = None,
        speed: tuple[float, float] | None = None,
        course: tuple[float, float] | None = None,
        unscaled: ArrayLike | None = None,
    ) -> Estimate:
        """As ``ParticleFilter.predict``; without odometry the increment between the
        last two estimates, turned by ``unscaled``'s turn when given."""
        assert self.gf is not None
        dt = float(dt_s) if dt_s is not None and dt_s > 0 else 1.0
        if delta is None and course is not None:  # the GPS course on the yaw bins
            k = self.gf.log_belief.shape[0]
            ll = course_log_likelihood(np.arange(k) * self.gf.yaw_step_deg, *course)
            self.gf.log_belief = self.gf._normalized(self.gf.log_belief + ll[:, None, None])
        if delta is None:
            n = self.noise
            inc = self.velocity_increment(dt)
            if unscaled is not None:
                inc[2] = float(np.asarray(unscaled, np.float64)[2])
            self.gf.predict(inc, scaled_noise(n.odometry, n.no_odometry_inflation))
        else:
            self.gf.predict(np.asarray(delta, np.float64))
        self._pending_dt = dt
        return self.gf.estimate()

    @property
    def log_ml(self) -> float | None:
        return self._log_ml

    def update(
        self,
        likelihood: VolumeLikelihood | None,
        gps_xy: ArrayLike | None,
        gps_cov: ArrayLike | None,
        proposal: VolumeLikelihood | None = None,
    ) -> Estimate:
        assert self.gf is not None  # exact filter: nothing to inject, proposal unused
        est = self.gf.update(likelihood, gps_xy, gps_cov)
        self._log_ml = self.gf.log_ml
        self._history = [*self._history[-1:], (est.pose.copy(), self._pending_dt)]
        self._recentre(est)
        return est

    def sample_poses(self, n: int) -> F64 | None:
        """``n`` cell poses drawn from the belief, for the /rho/particles topic."""
        if self.gf is None:
            return None
        lb = self.gf.log_belief
        p = np.exp(lb.reshape(-1) - lb.max())
        idx = self._rng.choice(p.size, n, p=p / p.sum())
        k, v, u = np.unravel_index(idx, lb.shape)
        xy = self.gf.region.pixel_to_world(np.column_stack([u, v]).astype(np.float64))
        return np.column_stack([xy, k * (360.0 / lb.shape[0])])


# the online estimators ``localize`` drives: both take the same calls (module docstring)
Tracker: TypeAlias = ParticleFilter | GridTracker


def make_tracker(
    kind: str,
    rng: np.random.Generator,
    noise: SensorNoise | None = None,
    particle: ParticleFilterConfig | None = None,
    grid: GridTrackerConfig | None = None,
) -> Tracker:
    """``particle`` or ``grid`` with its config, assuming the run's sensor ``noise``."""
    noise = noise or SensorNoise()
    if kind == "particle":
        return ParticleFilter(particle or ParticleFilterConfig(), rng, noise.odometry)
    if kind == "grid":
        return GridTracker(grid or GridTrackerConfig(), noise)
    raise ValueError(f"unknown filter {kind!r}")


__all__ = ["GridTracker", "GridTrackerConfig", "Tracker", "make_tracker"]
