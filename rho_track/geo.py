"""Geodesy and planar poses: WGS84 <-> ECEF <-> local ENU, Pose2 helpers, yaw convention.

Conventions (docs/ARCHITECTURE.md, Conventions; OrienterNet's):
- World frame: local ENU (x east, y north, z up) tangent at an origin (lat, lon, alt),
  computed exactly through ECEF (no flat-earth approximation).
- Heading ``yaw_deg``: compass degrees, clockwise from north, in [0, 360).
  The ENU math angle (counter-clockwise from east, radians, GTSAM's Pose2 theta) is
  ``theta = radians(90 - yaw_deg)``.
- A Pose2 array is ``[..., 3] (x_m, y_m, yaw_deg)``. A relative motion (odometry
  increment) is ``[..., 3] (forward_m, left_m, dyaw_deg)`` in the first pose's body
  frame, ``dyaw_deg`` clockwise-positive like the compass.

All functions are vectorized over NumPy arrays and work in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rho_track.errors import GeoError

# WGS84 ellipsoid
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = (WGS84_A**2 - WGS84_B**2) / WGS84_B**2  # second eccentricity squared

MAX_LOCAL_EXTENT_M = 25_000.0  # valid radius of a local ENU frame (ARCHITECTURE.md)

F64 = NDArray[np.float64]


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike = 0.0) -> F64:
    """WGS84 geodetic -> ECEF metres, ``[..., 3]``."""
    lat = np.radians(np.asarray(lat_deg, np.float64))
    lon = np.radians(np.asarray(lon_deg, np.float64))
    h = np.asarray(alt_m, np.float64)
    sin_lat = np.sin(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(ecef: ArrayLike) -> tuple[F64, F64, F64]:
    """ECEF ``[..., 3]`` -> (lat_deg, lon_deg, alt_m), Heikkinen's exact closed form."""
    p_xyz = np.asarray(ecef, np.float64)
    x, y, z = p_xyz[..., 0], p_xyz[..., 1], p_xyz[..., 2]
    a, b, e2, ep2 = WGS84_A, WGS84_B, WGS84_E2, WGS84_EP2
    p = np.hypot(x, y)
    f = 54.0 * b**2 * z**2
    g = p**2 + (1.0 - e2) * z**2 - e2 * (a**2 - b**2)
    c = e2**2 * f * p**2 / g**3
    s = np.cbrt(1.0 + c + np.sqrt(c**2 + 2.0 * c))
    k = s + 1.0 + 1.0 / s
    pp = f / (3.0 * k**2 * g**2)
    q = np.sqrt(1.0 + 2.0 * e2**2 * pp)
    r0 = -pp * e2 * p / (1.0 + q) + np.sqrt(
        np.maximum(
            0.5 * a**2 * (1.0 + 1.0 / q)
            - pp * (1.0 - e2) * z**2 / (q * (1.0 + q))
            - 0.5 * pp * p**2,
            0.0,
        )
    )
    u = np.sqrt((p - e2 * r0) ** 2 + z**2)
    v = np.sqrt((p - e2 * r0) ** 2 + (1.0 - e2) * z**2)
    z0 = b**2 * z / (a * v)
    alt = u * (1.0 - b**2 / (a * v))
    lat = np.degrees(np.arctan2(z + ep2 * z0, p))
    lon = np.degrees(np.arctan2(y, x))
    return lat, lon, alt


def _enu_rotation(lat_deg: float, lon_deg: float) -> F64:
    """Rotation ECEF -> ENU at (lat, lon): rows are the east, north, up unit vectors."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    return np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )


@dataclass(frozen=True)
class LocalFrame:
    """A local ENU frame tangent to the WGS84 ellipsoid at an origin."""

    origin_lat: float
    origin_lon: float
    origin_alt: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.origin_lat) and np.isfinite(self.origin_lon)):
            raise GeoError(f"ENU origin is not finite: ({self.origin_lat}, {self.origin_lon})")
        if not (-90.0 <= self.origin_lat <= 90.0 and -180.0 <= self.origin_lon <= 180.0):
            raise GeoError(f"ENU origin out of range: ({self.origin_lat}, {self.origin_lon})")

    @property
    def _rotation(self) -> F64:
        return _enu_rotation(self.origin_lat, self.origin_lon)

    @property
    def _origin_ecef(self) -> F64:
        return geodetic_to_ecef(self.origin_lat, self.origin_lon, self.origin_alt)

    def to_enu(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike = 0.0) -> F64:
        """Geodetic -> ENU metres ``[..., 3] (x east, y north, z up)``."""
        d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - self._origin_ecef
        return np.asarray(d @ self._rotation.T)

    def to_enu_xy(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> F64:
        """Geodetic (on the ellipsoid) -> ENU ``[..., 2] (x, y)``; up is dropped."""
        return self.to_enu(lat_deg, lon_deg, 0.0)[..., :2]

    def from_enu(self, x: ArrayLike, y: ArrayLike, z: ArrayLike = 0.0) -> tuple[F64, F64, F64]:
        """ENU metres -> (lat_deg, lon_deg, alt_m)."""
        enu = np.stack(np.broadcast_arrays(*(np.asarray(c, np.float64) for c in (x, y, z))), -1)
        ecef = enu @ self._rotation + self._origin_ecef
        return ecef_to_geodetic(ecef)

    def check_extent(self, xy: ArrayLike, what: str = "coordinates") -> None:
        """Raise GeoError if any point is NaN or farther than 25 km from the origin."""
        pts = np.asarray(xy, np.float64).reshape(-1, 2)
        if pts.size == 0:
            return
        if not np.all(np.isfinite(pts)):
            raise GeoError(f"{what}: NaN or infinite coordinates")
        r = float(np.max(np.hypot(pts[:, 0], pts[:, 1])))
        if r > MAX_LOCAL_EXTENT_M:
            raise GeoError(
                f"{what}: {r / 1000:.1f} km from the ENU origin, beyond the valid "
                f"{MAX_LOCAL_EXTENT_M / 1000:.0f} km"
            )


# ---------------------------------------------------------------- yaw convention


def wrap_yaw(yaw_deg: ArrayLike) -> F64:
    """Wrap compass degrees into [0, 360)."""
    w = np.mod(np.asarray(yaw_deg, np.float64), 360.0)
    return np.where(w >= 360.0, 0.0, w)  # mod can return 360.0 for tiny negatives


def yaw_difference(a_deg: ArrayLike, b_deg: ArrayLike) -> F64:
    """Signed smallest difference ``a - b`` in [-180, 180)."""
    d = np.asarray(a_deg, np.float64) - np.asarray(b_deg, np.float64)
    return np.mod(d + 180.0, 360.0) - 180.0


def yaw_error(a_deg: ArrayLike, b_deg: ArrayLike) -> F64:
    """Circular absolute heading error in [0, 180] degrees."""
    return np.abs(yaw_difference(a_deg, b_deg))


def yaw_to_enu_angle(yaw_deg: ArrayLike) -> F64:
    """Compass yaw (deg, clockwise from north) -> ENU angle (rad, ccw from east)."""
    t = np.radians(90.0 - np.asarray(yaw_deg, np.float64))
    return np.arctan2(np.sin(t), np.cos(t))


def enu_angle_to_yaw(theta_rad: ArrayLike) -> F64:
    """ENU angle (rad, ccw from east) -> compass yaw in [0, 360)."""
    return wrap_yaw(90.0 - np.degrees(np.asarray(theta_rad, np.float64)))


def yaw_to_direction(yaw_deg: ArrayLike) -> F64:
    """Unit heading vector ``[..., 2]`` (east, north) of a compass yaw."""
    r = np.radians(np.asarray(yaw_deg, np.float64))
    return np.stack([np.sin(r), np.cos(r)], axis=-1)


def circular_mean_yaw(yaw_deg: ArrayLike, weights: ArrayLike | None = None) -> float:
    """Weighted circular mean of compass yaws, in [0, 360)."""
    r = np.radians(np.asarray(yaw_deg, np.float64))
    w = np.ones_like(r) if weights is None else np.asarray(weights, np.float64)
    s, c = float(np.sum(w * np.sin(r))), float(np.sum(w * np.cos(r)))
    return float(wrap_yaw(np.degrees(np.arctan2(s, c))))


# ---------------------------------------------------------------- Pose2 algebra


def compose(poses: ArrayLike, deltas: ArrayLike) -> F64:
    """Apply relative motions ``[..., 3] (forward_m, left_m, dyaw_deg)`` to poses
    ``[..., 3] (x_m, y_m, yaw_deg)``; returns the new world poses."""
    p = np.asarray(poses, np.float64)
    d = np.asarray(deltas, np.float64)
    fwd = yaw_to_direction(p[..., 2])  # [...,2]
    left = np.stack([-fwd[..., 1], fwd[..., 0]], axis=-1)
    xy = p[..., :2] + d[..., 0:1] * fwd + d[..., 1:2] * left
    yaw = wrap_yaw(p[..., 2] + d[..., 2])
    return np.concatenate([xy, yaw[..., None]], axis=-1)


def between(a: ArrayLike, b: ArrayLike) -> F64:
    """Relative motion from pose ``a`` to pose ``b`` in ``a``'s body frame:
    ``[..., 3] (forward_m, left_m, dyaw_deg)``, so that ``compose(a, between(a, b)) == b``."""
    pa = np.asarray(a, np.float64)
    pb = np.asarray(b, np.float64)
    fwd = yaw_to_direction(pa[..., 2])
    d = pb[..., :2] - pa[..., :2]
    forward = d[..., 0] * fwd[..., 0] + d[..., 1] * fwd[..., 1]
    left = -d[..., 0] * fwd[..., 1] + d[..., 1] * fwd[..., 0]
    dyaw = yaw_difference(pb[..., 2], pa[..., 2])
    return np.stack([forward, left, dyaw], axis=-1)


def to_gtsam_xyt(poses: ArrayLike) -> F64:
    """Pose2 ``(x, y, yaw_deg)`` -> GTSAM Pose2 parameters ``(x, y, theta_rad)``."""
    p = np.asarray(poses, np.float64)
    return np.concatenate([p[..., :2], yaw_to_enu_angle(p[..., 2])[..., None]], axis=-1)


def from_gtsam_xyt(xyt: ArrayLike) -> F64:
    """GTSAM Pose2 parameters ``(x, y, theta_rad)`` -> ``(x, y, yaw_deg)``."""
    q = np.asarray(xyt, np.float64)
    return np.concatenate([q[..., :2], enu_angle_to_yaw(q[..., 2])[..., None]], axis=-1)
