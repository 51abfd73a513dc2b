"""Volume -> likelihood adapter: log p(image | x, y, yaw) at continuous world poses.

A fused RHO volume ``[K, H, W]`` is a log-probability over the tile's cells (the
contract of docs/ARCHITECTURE.md): entry ``(k, v, u)`` is the camera at tile pixel
``(u, v)`` (world ``grid.pixel_to_world((u, v))``) with compass yaw ``k * 360 / K``.
``VolumeLikelihood`` turns it into a measurement model for the filters:

- temperature: ``log_softmax(volume / T)`` (``T = 1`` takes the volume as calibrated);
- trilinear interpolation between cell centres, circular in yaw (bin K-1 neighbours 0);
- a robust floor: the likelihood is the mixture ``(1 - eps) p + eps / (K H W)`` of the
  volume and a uniform outlier component, so it is finite everywhere; outside the tile
  (beyond the half-pixel border) only the outlier component remains. The floor keeps one
  confidently wrong volume from annihilating the particles at the true pose.

Values are log-probabilities *per cell*; constants cancel inside one frame.
``modes()`` gives the volume's top-K modes with covariances fitted around each (for the
smoother), ``sample()`` draws poses from the volume (filter init and recovery).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.config import check
from rho_track.geo import wrap_yaw, yaw_difference
from rho_track.osm.raster import RasterGrid

F64 = NDArray[np.float64]
_BLOCK = 1024  # cells per block of the sampler


@dataclass(frozen=True)
class LikelihoodConfig:
    temperature: float = 1.0  # log-likelihood = log_softmax(volume / temperature)
    outlier_weight: float = 0.01  # eps of the uniform outlier component (sets the floor)
    mode_nats: float = 10.0  # modes() ignores peaks this far below the highest

    def __post_init__(self) -> None:
        check(self, positive=("temperature", "mode_nats"), fraction=("outlier_weight",))


@dataclass(frozen=True)
class VolumeMode:
    """One mode of one frame's volume: its pose, covariance and probability mass (a filter's
    posterior summary is an ``Estimate``)."""

    pose: F64  # [3] (x_m, y_m, yaw_deg), weighted mean of the window around the peak
    covariance: F64  # [3 x 3] world frame, order (x_m, y_m, yaw_deg)
    log_weight: float  # log of the volume's probability mass in that window
    peak_log_prob: float  # the volume's value at the peak cell


def logsumexp(a: NDArray[np.floating]) -> float:
    """``log(sum(exp(a)))`` in float64; ``-inf`` (or NaN) when the maximum is not finite."""
    m = float(np.max(a))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(a - m, dtype=np.float64))))


class VolumeLikelihood:
    """log p(image | pose) from one frame's volume ``[K, H, W]`` on its tile ``grid``.

    ``log_evidence`` (``rho_track.pipeline.volumes.VolumeMatcher.scored_volume``) is the
    log-normalizer the volume was divided by; with it, ``log_score`` is comparable between
    tiles (the filter's and the GPS fix's), which is how hypotheses on different tiles
    are weighed against each other (``ParticleFilter.log_ml``)."""

    def __init__(
        self,
        volume: ArrayLike,
        grid: RasterGrid,
        config: LikelihoodConfig = LikelihoodConfig(),
        log_evidence: float = 0.0,
    ) -> None:
        vol = np.asarray(volume, np.float32)
        self._source = vol  # the volume as given (``with_temperature``)
        self.log_evidence = float(log_evidence)
        if vol.ndim != 3 or vol.shape[1:] != (grid.height, grid.width):
            raise ValueError(f"volume {vol.shape} does not match the tile grid {grid}")
        if vol.shape[1] < 2 or vol.shape[2] < 2:
            raise ValueError(f"volume {vol.shape} is too small to interpolate")
        if not config.temperature > 0 or not 0 < config.outlier_weight < 1:
            raise ValueError(f"bad likelihood config {config}")
        self.grid = grid
        self.config = config
        self.num_yaw = vol.shape[0]
        self.yaw_step_deg = 360.0 / self.num_yaw
        n_cells = vol.size
        self.floor = float(np.log(config.outlier_weight / n_cells))
        self._log_inlier = float(np.log1p(-config.outlier_weight))
        lo = np.float32(self.floor - 50.0)  # -inf cells become finite, far below the floor
        vol = np.maximum(vol, lo)  # a copy: the caller's volume is never touched
        lse = 0.0
        if config.temperature != 1.0:
            vol = vol / np.float32(config.temperature)
            lse = logsumexp(vol)
            vol -= np.float32(lse)
        # log_likelihood + offset = the tempered unnormalized score (volume + log_evidence) / T
        self.offset = float(log_evidence) / config.temperature + lse
        self.peak = float(vol.max())
        if not np.isfinite(self.peak):
            raise ValueError("volume contains NaN")
        self._vol = np.ascontiguousarray(vol)  # [K,H,W] float32
        self._flat = self._vol.reshape(-1)
        self._sampler: tuple[NDArray[np.float32], F64, float] | None = None

    @property
    def volume(self) -> NDArray[np.float32]:
        """The tempered log-volume ``[K, H, W]`` (read it, do not write it)."""
        return self._vol

    @property
    def cell_volume(self) -> float:
        """Size of one cell in m^2 * deg."""
        return self.grid.resolution**2 * self.yaw_step_deg

    def with_temperature(self, temperature: float) -> VolumeLikelihood:
        """The same volume under another temperature (same tile, floor, evidence)."""
        if temperature == self.config.temperature:
            return self
        cfg = dataclasses.replace(self.config, temperature=temperature)
        return VolumeLikelihood(self._source, self.grid, cfg, self.log_evidence)

    @property
    def peak_score(self) -> float:
        """The highest unnormalized (tempered) score on the tile: ``peak + offset``."""
        return self.peak + self.offset

    @property
    def uniform_log_ml(self) -> float:
        """The log marginal likelihood of a uniform guess over the tile's cells on the
        unnormalized score (log-mean-exp of ``log_score`` over the cells): what a filter
        that has no view of the map (its tile off the map) is credited with."""
        return self.offset + logsumexp(self._vol) - float(np.log(self._vol.size))

    # ------------------------------------------------------------ evaluation

    def log_score(self, poses: ArrayLike) -> F64:
        """``log_likelihood + offset``: the unnormalized score of the frame at ``poses``,
        comparable between volumes of one frame on different tiles (the per-tile
        normalization removed; ``log_evidence`` of the constructor)."""
        return self.log_likelihood(poses) + self.offset

    def _pixels(self, p: F64) -> tuple[F64, F64, NDArray[np.bool_]]:
        """Tile pixel coordinates ``u, v`` of poses ``[N x 3]`` and whether each lies on
        the tile (within its half-pixel border)."""
        _, h_n, w_n = self._vol.shape
        uv = self.grid.world_to_pixel(p[:, :2])
        u, v = uv[:, 0], uv[:, 1]
        return u, v, (u >= -0.5) & (u <= w_n - 0.5) & (v >= -0.5) & (v <= h_n - 0.5)

    def contains(self, poses: ArrayLike) -> NDArray[np.bool_]:
        """``[N]`` whether each pose lies on the tile, where ``log_likelihood`` reads the
        volume; elsewhere only the floor remains."""
        return self._pixels(np.asarray(poses, np.float64).reshape(-1, 3))[2]

    def log_likelihood(self, poses: ArrayLike) -> F64:
        """``[N]`` log-likelihood at world poses ``[N x 3] (x_m, y_m, yaw_deg)``."""
        p = np.asarray(poses, np.float64).reshape(-1, 3)
        k_n, h_n, w_n = self._vol.shape
        u, v, inside = self._pixels(p)
        u = np.clip(u, 0.0, w_n - 1.0)
        v = np.clip(v, 0.0, h_n - 1.0)
        u0 = np.minimum(u.astype(np.intp), w_n - 2)
        v0 = np.minimum(v.astype(np.intp), h_n - 2)
        fu, fv = u - u0, v - v0
        kc = wrap_yaw(p[:, 2]) / self.yaw_step_deg
        k0f = np.floor(kc)
        fk = kc - k0f
        k0 = k0f.astype(np.intp) % k_n
        k1 = (k0 + 1) % k_n
        f = self._flat
        hw = h_n * w_n
        b0, b1 = k0 * hw + v0 * w_n + u0, k1 * hw + v0 * w_n + u0  # corner (u0, v0)
        val = np.zeros(len(p))
        for base, wk in ((b0, 1.0 - fk), (b1, fk)):
            c00, c01 = f[base], f[base + 1]
            c10, c11 = f[base + w_n], f[base + w_n + 1]
            top = c00 + fu * (c01 - c00)
            bot = c10 + fu * (c11 - c10)
            val += wk * (top + fv * (bot - top))
        ll = np.logaddexp(self._log_inlier + val, self.floor)
        return np.where(inside, ll, self.floor)

    def log_likelihood_beside(self, other: VolumeLikelihood, poses: ArrayLike) -> F64:
        """``log_likelihood`` where a pose is on this tile; elsewhere, where it is on
        ``other`` (a volume of the same frame on another tile: the GPS fix's), ``other``'s
        score on this volume's scale (``log_score`` is comparable between the tiles of one
        frame), never below this floor; elsewhere the floor."""
        p = np.asarray(poses, np.float64).reshape(-1, 3)
        ll = self.log_likelihood(p)
        off = ~self.contains(p) & other.contains(p)
        if off.any():
            ll[off] = np.maximum(other.log_score(p[off]) - self.offset, self.floor)
        return ll

    def _cell_index(self, poses: F64) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        k_n, h_n, w_n = self._vol.shape
        uv = np.rint(self.grid.world_to_pixel(poses[:, :2])).astype(np.intp)
        k = np.rint(wrap_yaw(poses[:, 2]) / self.yaw_step_deg).astype(np.intp) % k_n
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w_n) & (uv[:, 1] >= 0) & (uv[:, 1] < h_n)
        idx = k * h_n * w_n + np.clip(uv[:, 1], 0, h_n - 1) * w_n + np.clip(uv[:, 0], 0, w_n - 1)
        return idx, ok

    # ------------------------------------------------------------ sampling

    def _get_sampler(self) -> tuple[NDArray[np.float32], F64, float]:
        """Two-level inverse CDF: blocks of cells by their summed probability, then a
        cell inside the block (cheaper than one cumulative sum over all cells)."""
        if self._sampler is None:
            e = np.exp(self._flat - np.float32(self.peak))  # float32 [K*H*W]
            pad = (-len(e)) % _BLOCK
            if pad:
                e = np.concatenate([e, np.zeros(pad, np.float32)])
            rows = e.reshape(-1, _BLOCK)
            cdf = np.cumsum(rows.sum(1, dtype=np.float64))
            total = float(cdf[-1])
            cdf /= total
            cdf[-1] = 1.0
            self._sampler = (rows, cdf, float(np.log(total)) + self.peak)
        return self._sampler

    def sample(self, n: int, rng: np.random.Generator) -> F64:
        """``n`` poses ``[n x 3]`` drawn from the volume: a cell by its probability, then
        uniformly inside the cell (position and yaw bin)."""
        rows, cdf, _ = self._get_sampler()
        blocks = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(cdf) - 1)
        u = rng.random(n)
        cells = np.empty(n, np.intp)
        for s in range(0, n, 1024):  # bounded memory: 1024 x _BLOCK at a time
            b = blocks[s : s + 1024]
            c = np.cumsum(rows[b], axis=1, dtype=np.float64)  # [m, _BLOCK]
            j = np.sum(c <= (u[s : s + 1024] * c[:, -1])[:, None], axis=1)
            cells[s : s + 1024] = b * _BLOCK + np.minimum(j, _BLOCK - 1)
        _k_n, h_n, w_n = self._vol.shape
        k, rem = np.divmod(cells, h_n * w_n)
        v, u_px = np.divmod(rem, w_n)
        jit = rng.uniform(-0.5, 0.5, (n, 3))
        xy = self.grid.pixel_to_world(np.column_stack([u_px + jit[:, 0], v + jit[:, 1]]))
        yaw = wrap_yaw((k + jit[:, 2]) * self.yaw_step_deg)
        return np.column_stack([xy, yaw])

    def sample_log_density(self, poses: ArrayLike) -> F64:
        """Log density (per m^2 deg) of ``sample()`` at ``poses`` ``[N x 3]``; -inf
        outside the tile."""
        p = np.asarray(poses, np.float64).reshape(-1, 3)
        idx, ok = self._cell_index(p)
        _, _, log_total = self._get_sampler()
        val = self._flat[idx].astype(np.float64)
        dens = val - log_total - np.log(self.cell_volume)
        return np.where(ok, dens, -np.inf)

    # ------------------------------------------------------------ modes

    def modes(
        self,
        k: int = 3,
        window_m: float = 4.0,
        window_deg: float = 30.0,
        near: tuple[ArrayLike, float, float] | None = None,
    ) -> list[VolumeMode]:
        """The ``k`` heaviest modes (by probability mass), best first. Candidates (2k) are
        found greedily: each is the peak of what is left after suppressing the windows
        (+-window_m, +-window_deg) of the candidates before it, if it is a local maximum of
        the volume; its pose
        and covariance are the moments of the volume's probability in its window (minus
        the window's minimum, so a flat background does not inflate them), plus the
        quantization variance of a cell. ``near = (pose, radius_m, radius_deg)`` keeps to
        the peaks within that distance of ``pose`` (the volume's local evidence around an
        estimate); none when the region is off the tile."""
        k_n, h_n, w_n = self._vol.shape
        res = self.grid.resolution
        wp = max(1, round(window_m / res))
        wk = min(max(1, round(window_deg / self.yaw_step_deg)), (k_n - 1) // 2)
        work = self._vol.copy()
        top = self.peak
        if near is not None:
            p = np.asarray(near[0], np.float64)
            v, u = np.mgrid[0:h_n, 0:w_n]
            xy = self.grid.pixel_to_world(np.stack([u, v], -1))
            work[:, np.hypot(xy[..., 0] - p[0], xy[..., 1] - p[1]) > near[1]] = -np.inf
            d_deg = np.abs(yaw_difference(np.arange(k_n) * self.yaw_step_deg, p[2]))
            work[d_deg > near[2]] = -np.inf
            top = float(work.max())
            if not np.isfinite(top):
                return []
        out: list[VolumeMode] = []
        koff = np.arange(-wk, wk + 1)
        one = np.arange(-1, 2)
        for _ in range(50 * k):
            if len(out) == 2 * k:
                break
            flat = int(np.argmax(work))
            peak = float(work.reshape(-1)[flat])
            if peak <= top - self.config.mode_nats:
                break
            kk, vv, uu = (int(i) for i in np.unravel_index(flat, work.shape))
            ks = (kk + koff) % k_n
            vs = np.arange(max(vv - wp, 0), min(vv + wp + 1, h_n))
            us = np.arange(max(uu - wp, 0), min(uu + wp + 1, w_n))
            around = self._vol[
                np.ix_(
                    (kk + one) % k_n, np.clip(vv + one, 0, h_n - 1), np.clip(uu + one, 0, w_n - 1)
                )
            ]
            if peak < float(around.max()):  # the slope of a suppressed mode, not a mode
                work[np.ix_(ks, vs, us)] = -np.inf
                continue
            sub = self._vol[np.ix_(ks, vs, us)].astype(np.float64)  # [k,v,u]
            prob = np.exp(sub - peak)
            above = np.maximum(prob - prob.min(), 0.0)
            prob = above if above.sum() > 0 else prob  # a flat window keeps its moments
            prob /= prob.sum()
            pk, pv, pu = prob.sum((1, 2)), prob.sum((0, 2)), prob.sum((0, 1))
            xs = self.grid.x0 + us * res
            ys = self.grid.y0 - vs * res
            ds = koff * self.yaw_step_deg
            mean = np.array([pu @ xs, pv @ ys, pk @ ds])
            cx, cy, cd = xs - mean[0], ys - mean[1], ds - mean[2]
            cov = np.empty((3, 3))
            cov[0, 0] = pu @ cx**2
            cov[1, 1] = pv @ cy**2
            cov[2, 2] = pk @ cd**2
            cov[0, 1] = cov[1, 0] = float(np.einsum("kvu,v,u->", prob, cy, cx))
            cov[0, 2] = cov[2, 0] = float(np.einsum("kvu,k,u->", prob, cd, cx))
            cov[1, 2] = cov[2, 1] = float(np.einsum("kvu,k,v->", prob, cd, cy))
            cov += np.diag([res**2 / 12, res**2 / 12, self.yaw_step_deg**2 / 12])
            pose = np.array([mean[0], mean[1], float(wrap_yaw(kk * self.yaw_step_deg + mean[2]))])
            out.append(VolumeMode(pose, cov, logsumexp(sub), peak))
            work[np.ix_(ks, vs, us)] = -np.inf
        out.sort(key=lambda m: -m.log_weight)
        return out[:k]


def cell_poses(grid: RasterGrid, num_yaw: int) -> F64:
    """World poses ``[K, H, W, 3]`` of every cell of a volume on ``grid`` (the contract)."""
    v, u = np.mgrid[0 : grid.height, 0 : grid.width]
    xy = grid.pixel_to_world(np.stack([u, v], -1))  # [H,W,2]
    out = np.empty((num_yaw, grid.height, grid.width, 3))
    out[..., :2] = xy[None]
    out[..., 2] = (np.arange(num_yaw) * 360.0 / num_yaw)[:, None, None]
    return out


def gps_log_likelihood(
    xy: ArrayLike,
    fix_xy: ArrayLike,
    fix_cov: ArrayLike,
    inflation: float = 2.0,
    outlier_prob: float = 0.05,
    outlier_radius_m: float = 200.0,
) -> F64:
    """A weak, robust GPS likelihood ``[N]`` at positions ``[N x 2]``: the mixture
    ``(1 - p_out) N(xy; fix, inflation^2 * cov) + p_out / (pi r^2)``, so a fix that jumps
    100 m costs the true position a bounded log-likelihood instead of excluding it."""
    d = np.asarray(xy, np.float64).reshape(-1, 2) - np.asarray(fix_xy, np.float64)
    cov = np.asarray(fix_cov, np.float64)[:2, :2] * inflation**2
    info = np.linalg.inv(cov)
    m2 = np.einsum("ni,ij,nj->n", d, info, d)
    log_gauss = -0.5 * m2 - np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(cov))
    log_out = np.log(outlier_prob / (np.pi * outlier_radius_m**2))
    return np.logaddexp(np.log1p(-outlier_prob) + log_gauss, log_out)
