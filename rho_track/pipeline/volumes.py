"""Per-frame RHO volumes for ``localize``: encode a frame's views once, match them against
any number of map tiles.

A volume is the calibrated log-probability ``[K, H, W]`` float32 of the contract in
docs/ARCHITECTURE.md: ``log_softmax(log_probs / temperature)`` over the whole tile, entry
``(k, v, u)`` = the camera at tile pixel ``(u, v)`` with compass yaw ``k * 360 / K``.

Cameras: an equirectangular panorama gives the model's SUM views (``views_from_panorama``);
a pinhole frame (undistorted first when it has distortion) gives one view. A RHO checkpoint
(two branches) matches a pinhole-only frame with its pinhole branch alone: the front-view
BEV against the map, ``log_softmax`` of its scores, i.e. the single-branch OrienterNet-style
model inside RHO; a pinhole or raw360 checkpoint always matches its single view.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from filters.likelihood import logsumexp
from rho_track.camera import undistort_pinhole
from rho_track.model.inputs import views_from_panorama, views_from_pinhole
from rho_track.model.matching import correlate
from rho_track.model.pof import log_softmax_volume
from rho_track.model.rho import BranchTemplates, RhoModel, readout
from rho_track.osm.map import Tile
from rho_track.osm.raster import RasterGrid
from sequences.frame import Frame

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass
class EncodedFrame:
    """A frame's BEV features, computed once and matched against several tiles."""

    f_bev: Tensor  # [1,N,M,rows,cols]
    valid: Tensor  # [1,N,rows,cols] bool
    pinhole_only: bool  # a pinhole frame matched by a RHO checkpoint's pinhole branch
    # the matching templates, sampled once per frame; their spectra are computed at the
    # first tile of each FFT size and reused by the next (the filter's tile is usually
    # the per_frame tile's size)
    templates: BranchTemplates


class VolumeMatcher:
    """The model side of ``localize``: ``encode(frame)`` then ``volume(encoded, tile)``."""

    def __init__(
        self,
        model: RhoModel,
        temperature: float = 1.0,
        num_rotations: int = 64,
        temperature_pinhole: float | None = None,
    ):
        self.model = model.eval()
        self.cfg = model.cfg
        self.temperature = float(temperature)
        # a pinhole frame's (matched by the pinhole branch alone): its own calibration's
        self.temperature_pinhole = float(temperature_pinhole or temperature)
        self.num_rotations = int(num_rotations)

    def encode(self, frame: Frame) -> EncodedFrame | None:
        """Views of the frame through the image encoder, BEV projection and BEV net; None
        for a pinhole frame without intrinsics (it cannot be projected)."""
        img = frame.image
        assert img is not None, "localize reads frames with decoded images"
        cam = frame.camera
        if cam.model == "equirectangular":
            views, K = views_from_panorama(img, self.cfg)
            pinhole_only = False
        else:
            if cam.K is None:
                return None
            k = np.asarray(cam.K, np.float64)
            if cam.D and any(abs(d) > 0 for d in cam.D):
                h, w = img.shape[:2]
                hfov = math.degrees(2 * math.atan(w / (2 * k[0, 0])))
                img, k = undistort_pinhole(img, k, cam.D, (w, h), hfov)
            views, K = views_from_pinhole(img, k, self.cfg)
            pinhole_only = self.cfg.architecture == "rho"
        m = self.model
        with torch.inference_mode():
            f_bev, valid = m.encode_views(views[None], K[None])
            tmpl = m.templates(
                f_bev, valid, self.num_rotations, cache=True, pinhole_only=pinhole_only
            )
        return EncodedFrame(f_bev, valid, pinhole_only, tmpl)

    def temperature_of(self, enc: EncodedFrame) -> float:
        """The calibration of this frame's camera: pinhole frames have their own."""
        return self.temperature_pinhole if enc.pinhole_only else self.temperature

    def evidence_scale(self, enc: EncodedFrame) -> float:
        """How much a nat of this frame's tempered evidence is worth against a panorama's:
        ``temperature / temperature_pinhole`` for a pinhole frame (its log-likelihood
        differences are that much smaller), 1 for a panorama."""
        return self.temperature / self.temperature_pinhole if enc.pinhole_only else 1.0

    def _log_probs(self, enc: EncodedFrame, f_map: Tensor) -> tuple[Tensor, Tensor]:
        """The fused log-probability volume and the main branch's raw scores (the
        panorama branch of a RHO model, else the single branch), both ``[1,K,H,W]``."""
        m = self.model
        if enc.pinhole_only:
            assert enc.templates.pinhole is not None
            s = correlate(f_map, enc.templates.pinhole, scale=m.log_temperature.exp())
            return log_softmax_volume(s), s
        out = m.match(enc.f_bev, enc.valid, f_map, templates=enc.templates)
        raw = out["scores_pano"] if "scores_pano" in out else out["scores_pinhole"]
        return out["log_probs"], raw

    def volume(self, enc: EncodedFrame, tile: Tile) -> F32:
        """The calibrated volume ``[K, H, W]`` of the encoded frame on ``tile``."""
        return self.scored_volume(enc, tile)[0]

    def scored_volume(self, enc: EncodedFrame, tile: Tile) -> tuple[F32, float]:
        """The calibrated volume ``[K, H, W]`` and its log-evidence: the log-sum-exp over
        the tile of the main branch's raw scores (divided by the temperature), so that
        ``volume + log_evidence`` is (exactly for one branch, approximately for a fused
        volume) the unnormalized log-score of each pose. Unlike the volume, which is
        normalized per tile, that score does not depend on where the tile is: volumes of
        one frame on different tiles are compared through it (``filters.TileEvidence``)."""
        raster = torch.from_numpy(tile.raster.astype(np.int64))[None]  # 1,3,H,W
        with torch.inference_mode():
            lp, raw = self._log_probs(enc, self.model.map_encoder(raster))
            t = self.temperature_pinhole if enc.pinhole_only else self.temperature
            lp = log_softmax_volume(lp / t)
            log_ev = float(torch.logsumexp((raw / t).reshape(-1), 0))
        return np.ascontiguousarray(lp[0].numpy(), dtype=np.float32), log_ev


def readout_pose(volume: F32, grid: RasterGrid) -> F64:
    """The sub-cell pose ``[3] (x_m, y_m, yaw_deg)`` of a volume (``model.readout``)."""
    uvy = readout(torch.from_numpy(volume)[None])[0].numpy().astype(np.float64)
    xy = grid.pixel_to_world(uvy[:2])
    return np.array([xy[0], xy[1], uvy[2] % 360.0])


def position_marginal(volume: F32) -> F64:
    """``[H, W]`` probability of each position (the volume summed over yaw), sums to 1."""
    v = volume.astype(np.float64)
    m = float(v.max())
    p = np.exp(v - m).sum(axis=0)
    return np.asarray(p / p.sum())


def position_covariance(volume: F32, grid: RasterGrid, centre: F64) -> F64:
    """``[2 x 2]`` second moment (m^2) of the position marginal about ``centre`` ``[2]``:
    how far the volume's mass spreads from the estimate (multimodal volumes give a large
    one, which is honest for a single-frame fix)."""
    p = position_marginal(volume)
    h, w = p.shape
    xs = grid.x0 + np.arange(w) * grid.resolution - centre[0]
    ys = grid.y0 - np.arange(h) * grid.resolution - centre[1]
    pu, pv = p.sum(0), p.sum(1)
    cxy = float(ys @ p @ xs)
    cov = np.array([[pu @ xs**2, cxy], [cxy, pv @ ys**2]])
    return cov + np.eye(2) * grid.resolution**2 / 12


def crop_volume(vol: F32, log_ev: float, tile: Tile, px: int) -> tuple[F32, float, Tile]:
    """``px`` cells cut from each side of a volume ``[K, H, W]`` on ``tile``: renormalized
    over what is left, its log-evidence moved by the same amount (``volume + log_ev``,
    the unnormalized score, is unchanged), and the tile cut to match."""
    inner = np.ascontiguousarray(vol[:, px:-px, px:-px])
    lse = logsumexp(inner)
    g = tile.grid
    grid = dataclasses.replace(
        g, x0=g.x0 + px * g.resolution, y0=g.y0 - px * g.resolution,
        width=g.width - 2 * px, height=g.height - 2 * px,
    )  # fmt: skip
    cut = Tile(np.ascontiguousarray(tile.raster[:, px:-px, px:-px]), grid, tile.center_xy)
    return (inner - np.float32(lse)).astype(np.float32), log_ev + lse, cut
