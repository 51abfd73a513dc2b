"""Exact histogram Bayes filter on a world-fixed grid: the accuracy reference.

The belief is a log-probability ``[K, H, W]`` over a bounded region (a ``RasterGrid``,
0.5 m cells by default) times K yaw bins, with the same cell convention as a RHO volume
(entry ``(k, v, u)`` = pixel ``(u, v)`` of the region, yaw ``k * 360 / K``). Motion is a
warp plus a blur, following ``filters.motion`` exactly up to discretization:

1. every yaw slice is shifted by the increment rotated into the world at that slice's
   heading (bilinear, which keeps the mean exact), then blurred by the increment's
   position covariance rotated the same way, minus the variance the bilinear shift
   already added;
2. the yaw axis is shifted by ``dyaw`` and blurred by the heading noise, circularly.

Probability warped out of the region is lost (the belief is renormalized). It costs
O(K H W) per step, so it serves small problems: tests and the particle filter's check.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from filters.estimates import Estimate
from filters.likelihood import VolumeLikelihood, cell_poses, gps_log_likelihood
from filters.motion import OdometryNoise, increment_covariance
from rho_track.config import check
from rho_track.geo import wrap_yaw, yaw_difference, yaw_to_direction
from rho_track.osm.raster import RasterGrid

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class GridFilterConfig:
    num_yaw_bins: int = 64
    gps_inflation: float = 2.0  # as ParticleFilterConfig
    gps_outlier_prob: float = 0.05
    gps_outlier_radius_m: float = 200.0

    def __post_init__(self) -> None:
        check(
            self,
            at_least={"num_yaw_bins": 4, "gps_inflation": 1.0},
            fraction=("gps_outlier_prob",),
            positive=("gps_outlier_radius_m",),
        )


def _gaussian_kernel_2d(cov: F64) -> F64 | None:
    """A normalized zero-mean Gaussian kernel sampled at integer offsets, or None when
    it is narrower than a pixel (the identity)."""
    ev = np.linalg.eigvalsh(cov)
    if ev.max() < 0.01:
        return None
    cov = cov + np.eye(2) * 1e-6
    r = int(np.ceil(3.5 * np.sqrt(ev.max())))
    j, i = np.mgrid[-r : r + 1, -r : r + 1]
    d = np.stack([i, j], -1).astype(np.float64)
    m2 = np.einsum("...a,ab,...b->...", d, np.linalg.inv(cov), d)
    k = np.exp(-0.5 * m2)
    return np.asarray(k / k.sum())


def _shift_kernel_1d(shift: float, var: float) -> tuple[int, F64]:
    """Kernel taps for a shift of ``shift`` cells and blur variance ``var`` (cells^2):
    linear interpolation (exact mean) convolved with a sampled Gaussian whose variance is
    reduced by what the interpolation adds. Returns (first offset, taps)."""
    j0 = int(np.floor(shift))
    fr = shift - j0
    lin = np.array([1.0 - fr, fr])
    g_var = max(var - fr * (1.0 - fr), 0.0)
    if g_var > 1e-4:
        r = int(np.ceil(3.5 * np.sqrt(g_var)))
        x = np.arange(-r, r + 1)
        g = np.exp(-0.5 * x**2 / g_var)
        taps = np.convolve(lin, g / g.sum())
        return j0 - r, taps
    return j0, lin


class GridFilter:
    """Histogram filter over ``region`` x ``num_yaw_bins``; ``odometry``: the increments'
    noise (``filters.motion``)."""

    def __init__(
        self,
        region: RasterGrid,
        config: GridFilterConfig = GridFilterConfig(),
        odometry: OdometryNoise | None = None,
    ) -> None:
        self.region = region
        self.config = config
        self.odometry = odometry if odometry is not None else OdometryNoise()
        k = config.num_yaw_bins
        self.yaw_step_deg = 360.0 / k
        self.log_belief: F64 = np.full(
            (k, region.height, region.width), -np.log(k * region.width * region.height)
        )
        self._cells: F64 | None = None  # [K H W, 3] cell poses, made when first needed

    def _poses(self) -> F64:
        if self._cells is None:
            self._cells = cell_poses(self.region, self.log_belief.shape[0]).reshape(-1, 3)
        return self._cells

    def update_log_likelihood(self, log_lik: ArrayLike) -> None:
        """Multiply the belief by a likelihood given on its own cells (``[K, H, W]`` or a
        ``[H, W]`` position term broadcast over the yaws), in log space."""
        self.log_belief = self._normalized(self.log_belief + np.asarray(log_lik, np.float64))

    def initialize(self, gps_xy: ArrayLike | None = None, gps_cov: ArrayLike | None = None) -> None:
        """The prior: the GPS Gaussian with uniform yaw, or uniform without GPS."""
        k, h, w = self.log_belief.shape
        if gps_xy is None or gps_cov is None:
            self.log_belief = np.full((k, h, w), -np.log(k * h * w))
            return
        d = self._poses()[: h * w, :2] - np.asarray(gps_xy, np.float64)
        cov = np.asarray(gps_cov, np.float64)[:2, :2]
        m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
        self.log_belief = self._normalized(np.broadcast_to(-0.5 * m2.reshape(1, h, w), (k, h, w)))

    @staticmethod
    def _normalized(lb: F64) -> F64:
        m = float(lb.max())
        return np.asarray(lb - (m + np.log(np.exp(lb - m).sum())))

    def predict(self, delta: ArrayLike, noise: OdometryNoise | None = None) -> None:
        """Apply the odometry increment ``[3] (forward_m, left_m, dyaw_deg)`` with its
        noise (``noise``, else the filter's)."""
        d = np.asarray(delta, np.float64)
        cov = increment_covariance(d, noise if noise is not None else self.odometry)
        k_n, h, w = self.log_belief.shape
        res = self.region.resolution
        # the shift and blur in float32 (half the memory traffic of a large grid; cells
        # below exp(-87) of the peak are 0 after it, as below exp(-745) in float64)
        p = np.exp(self.log_belief - self.log_belief.max()).astype(np.float32)
        out = np.empty_like(p)
        for k in range(k_n):
            fwd = yaw_to_direction(k * self.yaw_step_deg)
            rot = np.array([[fwd[0], -fwd[1]], [fwd[1], fwd[0]]])  # body (fwd, left) -> ENU
            flip = np.diag([1.0, -1.0]) / res  # ENU metres -> pixels (v south)
            a = flip @ rot
            du, dv = a @ d[:2]
            warp = np.array([[1.0, 0.0, du], [0.0, 1.0, dv]])
            s = cv2.warpAffine(
                p[k], warp, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
            )
            fu, fv = du - np.floor(du), dv - np.floor(dv)
            blur = a @ cov[:2, :2] @ a.T - np.diag([fu * (1 - fu), fv * (1 - fv)])
            ev, vec = np.linalg.eigh(blur)
            kern = _gaussian_kernel_2d((vec * np.maximum(ev, 0.0)) @ vec.T)
            if kern is not None:
                s = cv2.filter2D(s, -1, kern, borderType=cv2.BORDER_CONSTANT)
            out[k] = s
        j0, taps = _shift_kernel_1d(d[2] / self.yaw_step_deg, cov[2, 2] / self.yaw_step_deg**2)
        rolled = np.zeros_like(out)
        for i, t in enumerate(taps):
            if t > 1e-12:
                rolled += t * np.roll(out, j0 + i, axis=0)
        tiny = np.finfo(np.float32).tiny
        self.log_belief = self._normalized(np.log(np.maximum(rolled, tiny)).astype(np.float64))

    def update(
        self,
        likelihood: VolumeLikelihood | None = None,
        gps_xy: ArrayLike | None = None,
        gps_cov: ArrayLike | None = None,
    ) -> Estimate:
        """Multiply by the volume's likelihood at every cell and the optional GPS term."""
        k, h, w = self.log_belief.shape
        lb = self.log_belief
        self.log_ml: float | None = None  # log marginal likelihood (unnormalized score)
        if likelihood is not None:
            lb = lb + likelihood.log_likelihood(self._poses()).reshape(k, h, w)
            m = float(lb.max())
            self.log_ml = m + float(np.log(np.exp(lb - m).sum())) + likelihood.offset
        if gps_xy is not None and gps_cov is not None:
            c = self.config
            g = gps_log_likelihood(
                self._poses()[: h * w, :2],
                gps_xy,
                gps_cov,
                c.gps_inflation,
                c.gps_outlier_prob,
                c.gps_outlier_radius_m,
            )
            lb = lb + g.reshape(1, h, w)
        self.log_belief = self._normalized(lb)
        return self.estimate()

    def estimate(self) -> Estimate:
        """Posterior mean (circular in yaw) and covariance over the whole grid."""
        return belief_estimate(np.exp(self.log_belief), self.region)


def belief_estimate(prob: F64, region: RasterGrid) -> Estimate:
    """Mean (circular in yaw) and covariance of a belief ``prob [K, H, W]`` over ``region``
    (not necessarily normalized; yaw bin ``k`` at ``k * 360 / K`` deg)."""
    prob = prob / prob.sum()
    k_n, h, w = prob.shape
    res = region.resolution
    xs = region.x0 + np.arange(w) * res
    ys = region.y0 - np.arange(h) * res
    yaws = np.arange(k_n) * (360.0 / k_n)
    pk, pv, pu = prob.sum((1, 2)), prob.sum((0, 2)), prob.sum((0, 1))
    r = np.radians(yaws)
    mean_yaw = float(wrap_yaw(np.degrees(np.arctan2(pk @ np.sin(r), pk @ np.cos(r)))))
    mean = np.array([pu @ xs, pv @ ys, mean_yaw])
    cx, cy, cd = xs - mean[0], ys - mean[1], yaw_difference(yaws, mean_yaw)
    cov = np.empty((3, 3))
    cov[0, 0], cov[1, 1], cov[2, 2] = pu @ cx**2, pv @ cy**2, pk @ cd**2
    cov[0, 1] = cov[1, 0] = float(np.einsum("kvu,v,u->", prob, cy, cx))
    cov[0, 2] = cov[2, 0] = float(np.einsum("kvu,k,u->", prob, cd, cx))
    cov[1, 2] = cov[2, 1] = float(np.einsum("kvu,k,v->", prob, cd, cy))
    return Estimate(mean, cov, 1.0)
