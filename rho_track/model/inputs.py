"""Model inputs from a panorama: the SUM views (or one pinhole view, or the raw panorama)
with their intrinsics, as the configured mode needs them."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from rho_track.camera import pinhole_from_equirect, pinhole_K, scale_intrinsics, split_panorama
from rho_track.model.configs import ModelConfig


def views_from_panorama(pano: NDArray[np.uint8], cfg: ModelConfig) -> tuple[Tensor, Tensor]:
    views: NDArray[Any]
    K: NDArray[Any]
    """Equirectangular RGB ``[H,W,3]`` -> views ``[N,3,h,w]`` uint8 and K ``[N,3,3]``."""
    size = (cfg.view_width, cfg.view_height)
    if cfg.architecture == "rho":
        sv = split_panorama(pano, cfg.num_views, size)
        views, K = np.stack(sv.views), np.repeat(sv.K[None], cfg.num_views, 0)
    elif cfg.architecture == "pinhole":
        v, k = pinhole_from_equirect(pano, size, cfg.pinhole_hfov_deg, 0.0)
        views, K = v[None], k[None]
    else:  # raw360: the panorama itself, read as a pinhole with f = W / (2 pi)
        v = cv2.resize(pano, size, interpolation=cv2.INTER_AREA)
        k = pinhole_K(*size, cfg.view_hfov_deg)
        assert abs(k[0, 0] - size[0] / (2 * math.pi)) < 1e-6
        views, K = v[None], k[None]
    t = torch.from_numpy(np.ascontiguousarray(views)).permute(0, 3, 1, 2)
    return t, torch.from_numpy(K).float()


def views_from_pinhole(
    image: NDArray[np.uint8], K: NDArray[np.float64], cfg: ModelConfig
) -> tuple[Tensor, Tensor]:
    """A pinhole-only frame (undistorted) -> one view resized to the model's width."""
    h, w = image.shape[:2]
    s = cfg.view_width / w
    size = (cfg.view_width, max(8, round(h * s)))
    v = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    k = scale_intrinsics(K, s, s)
    t = torch.from_numpy(np.ascontiguousarray(v)).permute(2, 0, 1)[None]
    return t, torch.from_numpy(k).float()[None]
