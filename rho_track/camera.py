"""Camera geometry: equirectangular <-> pinhole remaps (the SUM split + undistort).

Equirectangular convention (docs/ARCHITECTURE.md, Conventions): an image of W x H pixels
whose column ``j`` has its centre at azimuth ``-180 + (j + 0.5) * 360 / W`` degrees relative
to the camera heading (clockwise positive, like the compass), and row ``i`` its centre at
elevation ``90 - (i + 0.5) * 180 / H`` degrees. So the heading looks through the seam
between columns W/2 - 1 and W/2, and column 0 is behind the camera.

Pinhole convention: camera frame x right, y down, z forward, gravity-aligned; intrinsics
``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` with pixel centres at integer coordinates
(cx = (w - 1) / 2 for a centred principal point).

A pinhole view at relative yaw ``psi`` looks along azimuth ``psi`` (clockwise from the
heading). ``split_panorama`` gives N views at psi = 0, 360/N, 2 * 360/N, ... each of
horizontal FoV 360/N degrees (N = 3: the paper's three 120-degree views). The remap
tables are exact (each output pixel's ray is mapped to the panorama analytically) and
cached per geometry; sampling is bilinear, wrapping across the panorama's seam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.errors import ConfigError

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
Image = NDArray[Any]  # [H, W, C] uint8 or float32


def pinhole_K(width: int, height: int, hfov_deg: float) -> F64:
    """Intrinsics of a centred pinhole of horizontal FoV ``hfov_deg`` (square pixels)."""
    if not 0.0 < hfov_deg < 180.0:
        raise ConfigError(f"a pinhole's horizontal FoV must be in (0, 180) deg, got {hfov_deg}")
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: F64, sx: float, sy: float) -> F64:
    """The intrinsics of an image resized by ``sx`` x ``sy`` (pixel centres at integers:
    a centre ``c`` moves to ``(c + 0.5) s - 0.5``)."""
    out = np.array(K, np.float64)
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[1, 1] *= sy
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def equirect_pixel_to_angles(
    col: ArrayLike, row: ArrayLike, width: int, height: int
) -> tuple[F64, F64]:
    """Equirectangular pixel coordinates -> (azimuth_deg relative to heading, elevation_deg)."""
    az = -180.0 + (np.asarray(col, np.float64) + 0.5) * 360.0 / width
    el = 90.0 - (np.asarray(row, np.float64) + 0.5) * 180.0 / height
    return az, el


def angles_to_equirect_pixel(
    azimuth_deg: ArrayLike, elevation_deg: ArrayLike, width: int, height: int
) -> tuple[F64, F64]:
    """(azimuth_deg relative to heading, elevation_deg) -> continuous (col, row); the
    azimuth is wrapped into [-180, 180)."""
    az = np.mod(np.asarray(azimuth_deg, np.float64) + 180.0, 360.0) - 180.0
    col = (az + 180.0) * width / 360.0 - 0.5
    row = (90.0 - np.asarray(elevation_deg, np.float64)) * height / 180.0 - 0.5
    return col, row


def pinhole_rays(K: F64, width: int, height: int) -> F64:
    """Unit-free ray directions ``[H, W, 3]`` (x right, y down, z forward) of pixel centres."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def tilt_rays(d: F64, pitch_deg: float, roll_deg: float) -> F64:
    """Camera-frame rays ``[..., 3]`` of a camera rolled by ``roll_deg`` (about its optical
    axis, clockwise as seen from behind) and then pitched up by ``pitch_deg``, in the
    gravity-aligned frame of the same heading (x right, y down, z forward)."""
    if pitch_deg == 0.0 and roll_deg == 0.0:
        return d
    r, p = math.radians(roll_deg), math.radians(pitch_deg)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    x, y = x * math.cos(r) - y * math.sin(r), x * math.sin(r) + y * math.cos(r)
    y, z = y * math.cos(p) - z * math.sin(p), y * math.sin(p) + z * math.cos(p)
    return np.stack([x, y, z], axis=-1)


@lru_cache(maxsize=64)
def _pinhole_from_equirect_maps(
    pano_w: int,
    pano_h: int,
    out_w: int,
    out_h: int,
    hfov_deg: float,
    yaw_deg: float,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
) -> tuple[F32, F32]:
    K = pinhole_K(out_w, out_h, hfov_deg)
    d = tilt_rays(pinhole_rays(K, out_w, out_h), pitch_deg, roll_deg)
    az = yaw_deg + np.degrees(np.arctan2(d[..., 0], d[..., 2]))
    el = np.degrees(np.arctan2(-d[..., 1], np.hypot(d[..., 0], d[..., 2])))
    col, row = angles_to_equirect_pixel(az, el, pano_w, pano_h)
    map_x, map_y = col.astype(np.float32), row.astype(np.float32)
    map_x.setflags(write=False)
    map_y.setflags(write=False)
    return map_x, map_y


def pinhole_from_equirect(
    pano: Image,
    out_size: tuple[int, int],
    hfov_deg: float,
    yaw_deg: float = 0.0,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
) -> tuple[Image, F64]:
    """Render a pinhole view ``out_size = (w, h)`` looking at ``yaw_deg`` (relative to the
    panorama's heading, clockwise), pitched up by ``pitch_deg`` and rolled by ``roll_deg``
    (``tilt_rays``), from an equirectangular image. Returns (view, K)."""
    h, w = pano.shape[:2]
    ow, oh = out_size
    map_x, map_y = _pinhole_from_equirect_maps(
        w, h, ow, oh, float(hfov_deg), float(yaw_deg), float(pitch_deg), float(roll_deg)
    )
    view = cv2.remap(pano, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return view, pinhole_K(ow, oh, hfov_deg)


@dataclass(frozen=True)
class SplitViews:
    """The SUM split of one panorama: N pinhole views with shared intrinsics."""

    views: list[Image]  # N x [h, w, 3]
    yaws_deg: tuple[float, ...]  # relative yaw of each view (clockwise from the heading)
    K: F64  # [3 x 3]


def split_panorama(
    pano: Image, num_views: int = 3, out_size: tuple[int, int] = (256, 192)
) -> SplitViews:
    """SUM split + undistort: ``num_views`` pinhole views of 360/N-degree FoV at relative
    yaws 0, 360/N, ... (view 0 faces the heading)."""
    if num_views < 3:
        raise ConfigError(f"SUM needs at least 3 views (FoV < 180 deg), got {num_views}")
    hfov = 360.0 / num_views
    yaws = tuple(i * hfov for i in range(num_views))
    views = []
    K = pinhole_K(*out_size, hfov)
    for yaw in yaws:
        v, _ = pinhole_from_equirect(pano, out_size, hfov, yaw)
        views.append(v)
    return SplitViews(views, yaws, K)


def undistort_pinhole(
    image: Image,
    K: F64,
    dist: ArrayLike,
    out_size: tuple[int, int],
    hfov_deg: float,
) -> tuple[Image, F64]:
    """Remove OpenCV-model lens distortion and resample to a centred pinhole of
    ``hfov_deg`` at ``out_size``. Returns (image, new K)."""
    new_K = pinhole_K(*out_size, hfov_deg)
    m1, m2 = cv2.initUndistortRectifyMap(
        K, np.asarray(dist, np.float64), None, new_K, out_size, cv2.CV_32FC1
    )
    return cv2.remap(image, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT), new_K
