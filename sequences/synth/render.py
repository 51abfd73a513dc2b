"""Equirectangular panoramas of a 2.5D world, with per-pixel depth.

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

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sequences.synth._kernels import FAR_GROUND, SKY, render_columns
from sequences.synth.world import World

__all__ = [
    "FAR_GROUND",
    "SKY",
    "Appearance",
    "Panorama",
    "pixel_directions",
    "render_panorama",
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
    a = appearance or Appearance()
    x, y, yaw = (float(v) for v in pose)
    u, v = world.grid.world_to_pixel(np.array([x, y]))
    cam = np.array([u, v, world.grid.resolution, camera_height_m, yaw, max_distance_m])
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
