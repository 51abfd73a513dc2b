"""Equirectangular panoramas (and pinhole views, ``render_pinhole``) of a 2.5D world, with
per-pixel depth.

Image convention (docs/ARCHITECTURE.md, Conventions; ``sequences.frame.CameraInfo``, and the one
remap implementation, ``rho_track.camera``): a ``W x H`` equirectangular panorama whose

- column ``c`` has its centre at compass yaw ``heading - 180 + (c + 0.5) * 360 / W``
  degrees: column 0 starts at -180 deg relative to the camera heading (behind it), the
  heading looks through the seam between columns ``W/2 - 1`` and ``W/2``, yaw grows to
  the right (clockwise);
- row ``r`` has its centre at elevation ``90 - (r + 0.5) * 180 / H`` degrees: row 0 starts
  at +90 deg (zenith), the horizon is the seam between rows ``H/2 - 1`` and ``H/2``.

Method: the world is a height map (``World``); for each image column the ray is marched
front to back through every cell it crosses (an exact grid traversal, so a one-cell post or
fence is never skipped), keeping the highest row drawn so far (a y-buffer). A cell draws
its vertical face at the distance where the ray enters it and its top surface between
entry and exit, so every pixel knows the surface it hits and its distance; tree crowns are
floating blocks the ray sees under. Walls are shaded by their normal and a seeded sun;
facades get seeded window patterns; far surfaces fade into the horizon haze; then mild
sensor noise. ``depth`` is the range along each pixel's ray (m); ``inf`` for sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.camera import pinhole_K, pinhole_rays, tilt_rays
from rho_track.config import check
from rho_track.errors import ConfigError
from sequences.synth._kernels import FAR_GROUND, SKY, render_columns
from sequences.synth.world import World

__all__ = [
    "FAR_GROUND",
    "SKY",
    "Appearance",
    "Panorama",
    "PinholeCamera",
    "pixel_directions",
    "render_panorama",
    "render_pinhole",
    "sample_appearance",
]

DEFAULT_WIDTH = 1024
DEFAULT_HEIGHT = 512
DEFAULT_MAX_DISTANCE_M = 200.0


@dataclass(frozen=True)
class Appearance:
    """Lighting and colours of one sequence (seeded by ``sample_appearance``)."""

    sun_azimuth_deg: float = 150.0  # compass
    sun_elevation_deg: float = 35.0
    ambient: float = 0.55
    diffuse: float = 0.55
    haze_m: float = 900.0  # e-folding distance of the horizon haze
    sky_horizon: tuple[float, float, float] = (196.0, 208.0, 220.0)
    sky_zenith: tuple[float, float, float] = (92.0, 138.0, 198.0)
    far_ground: tuple[float, float, float] = (120.0, 120.0, 116.0)
    exposure: float = 1.0
    noise_sigma: float = 2.0  # sensor noise, grey levels
    lit_windows: float = 0.08  # fraction of windows with the lights on
    texture_seed: int = 0

    def __post_init__(self) -> None:
        check(
            self,
            positive=("haze_m", "exposure"),
            non_negative=("ambient", "diffuse", "noise_sigma"),
            fraction=("lit_windows",),
        )
        if not (math.isfinite(self.sun_azimuth_deg) and -90.0 <= self.sun_elevation_deg <= 90.0):
            raise ConfigError(
                "Appearance.sun_azimuth_deg must be finite and sun_elevation_deg in [-90, 90], "
                f"got {self.sun_azimuth_deg!r}, {self.sun_elevation_deg!r}"
            )
        for name in ("sky_horizon", "sky_zenith", "far_ground"):
            rgb = getattr(self, name)
            if len(rgb) != 3 or not all(math.isfinite(c) for c in rgb):
                raise ConfigError(f"Appearance.{name} must be 3 finite values (RGB), got {rgb!r}")

    @property
    def sun_vector(self) -> NDArray[np.float64]:
        """Unit vector towards the sun, ENU."""
        a, e = np.radians(self.sun_azimuth_deg), np.radians(self.sun_elevation_deg)
        return np.array([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)])


def sample_appearance(rng: np.random.Generator) -> Appearance:
    """A seeded daylight appearance: sun, sky palette, haze, exposure."""
    overcast = float(rng.uniform(0.0, 1.0))
    hz = np.array([196.0, 208.0, 220.0]) * rng.uniform(0.92, 1.05) + rng.normal(0, 5, 3)
    zen = np.array([92.0, 138.0, 198.0]) * (1 - 0.4 * overcast) + overcast * np.array([90, 70, 30])
    zen += rng.normal(0, 6, 3)
    return Appearance(
        sun_azimuth_deg=float(rng.uniform(0.0, 360.0)),
        sun_elevation_deg=float(rng.uniform(15.0, 60.0)),
        ambient=float(rng.uniform(0.45, 0.6) + 0.15 * overcast),
        diffuse=float(rng.uniform(0.45, 0.65) * (1.0 - 0.6 * overcast)),
        haze_m=float(rng.uniform(500.0, 1500.0)),
        sky_horizon=(float(hz[0]), float(hz[1]), float(hz[2])),
        sky_zenith=(float(zen[0]), float(zen[1]), float(zen[2])),
        far_ground=(120.0, 120.0, 116.0),
        exposure=float(rng.uniform(0.9, 1.1)),
        noise_sigma=float(rng.uniform(1.0, 3.0)),
        lit_windows=float(rng.uniform(0.0, 0.15)),
        texture_seed=int(rng.integers(0, 2**31 - 1)),
    )


@dataclass(frozen=True)
class Panorama:
    """A rendered panorama: ``image`` [H x W x 3] uint8 RGB, ``depth`` [H x W] float32 range
    (m, ``inf`` = sky), ``label`` [H x W] uint8 world material (``SKY``, ``FAR_GROUND``)."""

    image: NDArray[np.uint8]
    depth: NDArray[np.float32]
    label: NDArray[np.uint8]


def pixel_directions(width: int, height: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Relative yaw (deg, per column) and elevation (deg, per row) of pixel centres: the
    convention of the module docstring, ``rho_track.camera.equirect_pixel_to_angles``."""
    yaw = -180.0 + (np.arange(width) + 0.5) * 360.0 / width
    elev = 90.0 - (np.arange(height) + 0.5) * 180.0 / height
    return yaw, elev


def render_panorama(
    world: World,
    pose: NDArray[np.float64] | tuple[float, float, float],
    camera_height_m: float,
    appearance: Appearance | None = None,
    rng: np.random.Generator | None = None,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    max_distance_m: float = DEFAULT_MAX_DISTANCE_M,
) -> Panorama:
    """Render the panorama seen from ``pose`` = (x_m, y_m, yaw_deg) in the world's frame at
    ``camera_height_m`` above the ground. Sensor noise is drawn from ``rng`` (none when
    ``rng`` is None, so a render is then a pure function of its arguments)."""
    return _render(world, pose, camera_height_m, appearance, rng, width, height,
                   max_distance_m, 360.0)  # fmt: skip


def _render(
    world: World,
    pose: NDArray[np.float64] | tuple[float, float, float],
    camera_height_m: float,
    appearance: Appearance | None,
    rng: np.random.Generator | None,
    width: int,
    height: int,
    max_distance_m: float,
    span_deg: float,
) -> Panorama:
    """An equirectangular strip of ``span_deg`` of yaw centred on the pose's heading, all
    elevations (the panorama when ``span_deg`` is 360): columns ``span / width`` degrees
    apart, rows ``180 / height``."""
    a = appearance or Appearance()
    x, y, yaw = (float(v) for v in pose)
    u, v = world.grid.world_to_pixel(np.array([x, y]))
    cam = np.array([u, v, world.grid.resolution, camera_height_m, yaw, max_distance_m, span_deg])
    s = a.sun_vector
    light = np.array(
        [
            *s,
            a.ambient,
            a.diffuse,
            a.haze_m,
            world.max_height + 0.01,
            float(a.texture_seed % (2**20)),
            a.lit_windows,
        ]
    )
    sky = np.array([a.sky_horizon, a.sky_zenith, a.far_ground], np.float64)
    rgb = np.empty((height, width, 3), np.float32)
    depth = np.empty((height, width), np.float32)
    label = np.empty((height, width), np.uint8)
    st = world.styles
    render_columns(
        world.height,
        world.base,
        world.albedo,
        world.material,
        world.style,
        st.facade,
        st.roof,
        st.window,
        st.layout,
        cam,
        light,
        sky,
        rgb,
        depth,
        label,
    )
    if a.exposure != 1.0:
        rgb *= np.float32(a.exposure)
    if rng is not None and a.noise_sigma > 0:
        rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(a.noise_sigma)
    np.clip(rgb, 0.0, 255.0, out=rgb)
    return Panorama(rgb.astype(np.uint8), depth, label)


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera on the vehicle (a dashcam, a phone): image size, horizontal FoV, its
    pitch (up) and roll (clockwise seen from behind) off level, and OpenCV plumb_bob
    distortion ``D`` = (k1, k2, p1, p2, k3), empty for none."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 90.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    D: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 8:
            raise ConfigError(
                f"pinhole size {self.width} x {self.height} is too small (width >= 16, height >= 8)"
            )
        if not 10.0 <= self.hfov_deg <= 150.0:
            raise ConfigError(f"hfov_deg must be in [10, 150], got {self.hfov_deg}")
        if not (abs(self.pitch_deg) <= 30.0 and abs(self.roll_deg) <= 30.0):  # NaN too
            raise ConfigError("pitch_deg and roll_deg must be within +-30 deg")
        if len(self.D) not in (0, 4, 5):
            raise ConfigError(f"D holds k1, k2, p1, p2[, k3], got {len(self.D)} values")
        if not all(math.isfinite(d) for d in self.D):
            raise ConfigError(f"PinholeCamera.D must be finite, got {self.D!r}")

    @property
    def K(self) -> NDArray[np.float64]:
        return pinhole_K(self.width, self.height, self.hfov_deg)

    def rays(self) -> NDArray[np.float64]:
        """Each pixel centre's ray ``[H, W, 3]`` in the level frame of the heading (x right,
        y down, z forward): undistorted, then tilted by the pitch and roll."""
        K = self.K
        if any(d != 0.0 for d in self.D):
            u, v = np.meshgrid(np.arange(self.width, dtype=np.float64),
                               np.arange(self.height, dtype=np.float64))  # fmt: skip
            pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
            # iterated to convergence: the default 5 steps leave pixels off near the corners
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            D = np.asarray(self.D, np.float64)
            n = cv2.undistortPoints(pts, K, D, R=None, P=None, criteria=crit)
            n = n.reshape(self.height, self.width, 2)
            d = np.concatenate([n, np.ones((self.height, self.width, 1))], -1).astype(np.float64)
        else:
            d = pinhole_rays(K, self.width, self.height)
        return tilt_rays(d, self.pitch_deg, self.roll_deg)


def render_pinhole(
    world: World,
    pose: NDArray[np.float64] | tuple[float, float, float],
    camera_height_m: float,
    camera: PinholeCamera,
    appearance: Appearance | None = None,
    rng: np.random.Generator | None = None,
    max_distance_m: float = DEFAULT_MAX_DISTANCE_M,
) -> Panorama:
    """What ``camera`` sees from ``pose`` (its heading the pose's yaw): an equirectangular
    strip over the yaws its rays span, at the pinhole's angular resolution at the centre
    (``f`` px per radian), remapped to the pinhole's pixels; ``depth`` is the range along
    each pixel's ray and ``label`` its material, as a panorama's (nearest strip pixel)."""
    d = camera.rays()
    az = np.degrees(np.arctan2(d[..., 0], d[..., 2]))  # relative to the heading, clockwise
    el = np.degrees(np.arctan2(-d[..., 1], np.hypot(d[..., 0], d[..., 2])))
    ppd = camera.K[0, 0] * math.pi / 180.0  # px per degree at the image centre
    span = min(360.0, 2.0 * float(np.abs(az).max()) + 4.0 / ppd + 1.0)
    cols, rows = max(8, math.ceil(span * ppd)), max(8, math.ceil(180.0 * ppd))
    strip = _render(world, pose, camera_height_m, appearance, rng, cols, rows,
                    max_distance_m, span)  # fmt: skip
    map_x = ((az + 0.5 * span) * cols / span - 0.5).astype(np.float32)
    map_y = ((90.0 - el) * rows / 180.0 - 0.5).astype(np.float32)
    image = cv2.remap(strip.image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    nearest = (cv2.INTER_NEAREST, cv2.BORDER_REPLICATE)
    depth = cv2.remap(strip.depth, map_x, map_y, nearest[0], borderMode=nearest[1])
    label = cv2.remap(strip.label, map_x, map_y, nearest[0], borderMode=nearest[1])
    return Panorama(np.asarray(image, np.uint8), np.asarray(depth, np.float32),
                    np.asarray(label, np.uint8))  # fmt: skip
