# ruff: noqa: RUF046  (explicit int() keeps numba's integer typing obvious)
"""Numba kernels of the synthetic-data pipeline: panorama ray marching and albedo baking.

Compiled on first use and cached on disk (``cache=True``). Pure functions of their
arguments: the same inputs give the same bytes, so seeded renders are reproducible.

The cache goes where numba puts it (``NUMBA_CACHE_DIR``, else ``__pycache__`` beside this
file); for a user who can write neither (an installed package, a read-only HOME) it goes
to a per-user folder in the temporary directory, and where nothing is writable the kernels
compile without caching (``cache_setting``), instead of numba's "cannot cache function"
error.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange


def _writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (made if missing): tried, not
    inferred from permission bits."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe.", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def cache_setting(
    here: Path, cache_dir: str, writable: Callable[[Path], bool] = _writable
) -> tuple[bool, str]:
    """(cache?, the cache folder numba should use) given numba's configured
    ``cache_dir`` ("" = beside the sources in ``here/__pycache__``)."""
    if cache_dir:
        return (True, cache_dir) if writable(Path(cache_dir)) else (False, cache_dir)
    if writable(here / "__pycache__"):
        return True, ""
    tmp = Path(tempfile.gettempdir()) / f"rho-track-numba-{os.getuid()}"
    return (True, str(tmp)) if writable(tmp) else (False, "")


CACHE, _cache_dir = cache_setting(Path(__file__).parent, getattr(numba.config, "CACHE_DIR", ""))
setattr(numba.config, "CACHE_DIR", _cache_dir)  # noqa: B010 (numba.config has no stubs)

SKY = 255  # label of sky pixels
FAR_GROUND = 254  # label of ground beyond the world raster / the marching range
_M_BUILDING = 12
_M_TRUNK = 13
_M_CROWN = 14
_M_HEDGE = 18
_GROUND_MAX_M = 0.3  # cells up to this height count as ground for the camera's own z


@njit(cache=CACHE, inline="always")
def _hash01(a: int, b: int, c: int) -> float:
    """Deterministic pseudo-random number in [0, 1) from three integers."""
    h = (a * 73856093) ^ (b * 19349663) ^ (c * 83492791)
    h = h & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B
    h = h & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B
    h = h & 0xFFFFFFFF
    h = (h >> 16) ^ h
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=CACHE, inline="always")
def _row(z: float, d: float, cam_z: float, rows_per_deg: float) -> float:
    """Continuous image row of a point at height ``z`` and horizontal distance ``d``."""
    return (90.0 - math.degrees(math.atan2(z - cam_z, d))) * rows_per_deg - 0.5


@njit(cache=CACHE, inline="always")
def _surface_colour(
    out_rgb, r, c, mat, is_face, floating, face_shade, top_shade, zp, z, along, s_i, zb,
    albedo, iv, iu, facade, roof, window, layout, sky, seed, lit_frac,
):  # fmt: skip
    """Pixel (r, c) on a solid surface of material ``mat``: a building's facade (windows
    on a per-style lattice, some lit) or roof, a trunk's bark, a hedge, or textured
    ground, shaded by the sun on its face or top (before haze)."""
    if mat == _M_BUILDING:
        if is_face:
            lay = layout[s_i]
            fz = zp / lay[0]
            fs = along / lay[1]
            wz = abs(fz - math.floor(fz) - 0.55) < 0.5 * lay[3]
            ws = abs(fs - math.floor(fs) - 0.5) < 0.5 * lay[2]
            if wz and ws and zp > 1.0 and zp < z - 0.5:
                k = _hash01(int(math.floor(fs)), int(math.floor(fz)), seed + s_i)
                g = 0.75 + 0.5 * k
                lit = 1.0 if k < lit_frac else 0.0
                for ch in range(3):
                    out_rgb[r, c, ch] = (
                        window[s_i, ch] * g * (0.6 + 0.4 * face_shade)
                        + (0.35 * sky[0, ch] * (1.0 - lit) + lit * (180.0 + 40.0 * ch)) * 0.5
                    )
            else:
                grime = 0.92 + 0.08 * _hash01(int(math.floor(fz * 4)), s_i, seed)
                for ch in range(3):
                    out_rgb[r, c, ch] = facade[s_i, ch] * face_shade * grime
        else:
            for ch in range(3):
                out_rgb[r, c, ch] = roof[s_i, ch] * top_shade
        return
    shade = face_shade if is_face else top_shade
    if floating:  # ground under a crown: shadowed
        shade *= 0.6
    tex = 1.0
    if mat == _M_TRUNK and zp < zb:
        for ch in range(3):
            out_rgb[r, c, ch] = (92.0, 70.0, 52.0)[ch] * shade
    else:
        if mat == _M_TRUNK or mat == _M_HEDGE:
            tex = 0.65 + 0.55 * _hash01(r, c, seed)
        for ch in range(3):
            out_rgb[r, c, ch] = albedo[iv, iu, ch] * shade * tex


@njit(cache=CACHE, inline="always")
def _crown(
    out_rgb, out_depth, out_label, filled, c, iu, iv, z, zb, d_in, d_out, cam_z,
    rows_per_deg, hi, isec_t, albedo, ambient, diffuse, sz, haze, sky, seed,
):  # fmt: skip
    """The rows of column ``c`` a floating crown block [zb, z] covers between d_in and
    d_out: leaf texture, lighter on top, hazed."""
    dn = max(d_in, 1e-6)
    r0 = math.ceil(min(_row(z, dn, cam_z, rows_per_deg), _row(z, d_out, cam_z, rows_per_deg)))
    r1 = math.floor(max(_row(zb, dn, cam_z, rows_per_deg), _row(zb, d_out, cam_z, rows_per_deg)))
    r0 = max(r0, 0)
    r1 = min(r1, hi - 1)
    for r in range(r0, r1 + 1):
        if filled[r]:
            continue
        filled[r] = True
        rng_m = dn * isec_t[r]
        leaf = 0.55 + 0.6 * _hash01(r, c, seed + iu * 7 + iv)
        up = (r0 + 0.5 - r) / max(r1 - r0 + 1.0, 1.0) + 0.5  # lighter on top
        shade = (ambient + diffuse * max(sz, 0.0) * (0.4 + 0.6 * up)) * leaf
        f = 1.0 - math.exp(-rng_m / haze)
        for ch in range(3):
            out_rgb[r, c, ch] = albedo[iv, iu, ch] * shade * (1.0 - f) + sky[0, ch] * f
        out_depth[r, c] = rng_m
        out_label[r, c] = _M_CROWN


@njit(cache=CACHE, inline="always")
def _beyond(
    out_rgb, out_depth, out_label, filled, c, az, hi, elev_t, tan_t, isec_t, cam_z, haze,
    sx, sy, sz, sky,
):  # fmt: skip
    """Rows of column ``c`` nothing covered: far ground below the horizon (hazed), sky
    above (horizon-to-zenith blend and the sun's glow), depth inf."""
    for r in range(hi):
        if filled[r]:
            continue
        elev = elev_t[r]
        if elev < 0.0:
            dh = cam_z / -tan_t[r]
            rng_m = dh * isec_t[r]
            f = 1.0 - math.exp(-rng_m / haze)
            for ch in range(3):
                out_rgb[r, c, ch] = sky[2, ch] * (1.0 - f) + sky[0, ch] * f
            out_depth[r, c] = rng_m
            out_label[r, c] = FAR_GROUND
        else:
            t = math.sqrt(math.sin(elev))
            cx = math.cos(elev) * math.sin(az)
            cy = math.cos(elev) * math.cos(az)
            cs = cx * sx + cy * sy + math.sin(elev) * sz
            glow = math.exp((cs - 1.0) * 40.0) * 120.0 + (300.0 if cs > 0.9995 else 0.0)
            for ch in range(3):
                out_rgb[r, c, ch] = sky[0, ch] * (1.0 - t) + sky[1, ch] * t + glow
            out_depth[r, c] = np.inf
            out_label[r, c] = SKY


@njit(cache=CACHE, parallel=True)
def render_columns(
    height,  # f32 [H, W]
    base,  # f32 [H, W]
    albedo,  # u8 [H, W, 3]
    material,  # u8 [H, W]
    style,  # u8 [H, W]
    facade,  # u8 [S, 3]
    roof,  # u8 [S, 3]
    window,  # u8 [S, 3]
    layout,  # f32 [S, 4]
    cam,  # f64 [7]: u, v (continuous cell), res_m, camera height above ground, yaw_deg (the
    #       centre of the columns), max_dist_m, yaw span of the columns (deg; 360: a panorama)
    light,  # f64 [9]: sun x, y, z (unit, ENU), ambient, diffuse, haze_m, zmax_m, seed, window_lit
    sky,  # f64 [3, 3]: horizon, zenith, far-ground RGB
    out_rgb,  # f32 [Hi, Wi, 3] (0..255, linear)
    out_depth,  # f32 [Hi, Wi] range (m), inf for sky
    out_label,  # u8 [Hi, Wi] material, SKY, FAR_GROUND
):
    hh, ww = height.shape
    hi, wi = out_depth.shape
    cu, cv, res, cam_h, yaw, max_dist = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5]
    span = cam[6]
    sx, sy, sz = light[0], light[1], light[2]
    ambient, diffuse, haze, zmax = light[3], light[4], light[5], light[6]
    seed = int(light[7])
    lit_frac = light[8]
    rows_per_deg = hi / 180.0
    pix_rad = 2.0 * math.pi / wi * (span / 360.0)  # a column's angle: far samples this far apart
    iu0 = int(math.floor(cu + 0.5))
    iv0 = int(math.floor(cv + 0.5))
    cam_z = cam_h
    if 0 <= iu0 < ww and 0 <= iv0 < hh and height[iv0, iu0] <= _GROUND_MAX_M:
        cam_z += height[iv0, iu0]
    top_shade = ambient + diffuse * max(sz, 0.0)
    elev_t = np.empty(hi)  # per-row tables: elevation (rad), tan, 1 / cos
    tan_t = np.empty(hi)
    isec_t = np.empty(hi)
    for r in range(hi):
        e = math.radians(90.0 - (r + 0.5) / rows_per_deg)
        elev_t[r] = e
        tan_t[r] = math.tan(e)
        isec_t[r] = 1.0 / max(math.cos(e), 1e-6)
    for c in prange(wi):
        filled = np.zeros(hi, np.bool_)
        az = math.radians(yaw - 0.5 * span + span * (c + 0.5) / wi)
        du = math.sin(az)  # east
        dv = -math.cos(az)  # rows grow southwards
        iu, iv = iu0, iv0
        step_u = 1 if du > 0 else -1
        step_v = 1 if dv > 0 else -1
        tdu = 1.0 / abs(du) if abs(du) > 1e-12 else 1e30
        tdv = 1.0 / abs(dv) if abs(dv) > 1e-12 else 1e30
        tmu = ((iu + 0.5 * step_u) - cu) / du if abs(du) > 1e-12 else 1e30
        tmv = ((iv + 0.5 * step_v) - cv) / dv if abs(dv) > 1e-12 else 1e30
        t_in = 0.0
        side = -1
        coarse = False
        ytop = hi  # rows >= ytop are all filled
        while True:
            if iu < 0 or iu >= ww or iv < 0 or iv >= hh:
                break
            if coarse:
                t_out = t_in + max(1.0, t_in * pix_rad)
            else:
                t_out = min(tmu, tmv)
            d_in = t_in * res
            d_out = t_out * res
            if d_in > max_dist or ytop <= 0:
                break
            if d_in > 0.0 and zmax - cam_z < d_in * tan_t[ytop - 1]:
                break  # nothing farther can rise above what is drawn
            z = float(height[iv, iu])
            mat = material[iv, iu]
            floating = mat == _M_CROWN and base[iv, iu] > 0.05
            zs = 0.0 if floating else z  # top of the solid part
            # ---- solid part: the face at d_in, the top surface between d_in and d_out
            r_face = math.ceil(_row(zs, max(d_in, 1e-9), cam_z, rows_per_deg))
            if zs < cam_z:
                r_top = math.ceil(_row(zs, d_out, cam_z, rows_per_deg))
            else:
                r_top = r_face
            r_top = max(r_top, 0)
            if r_top < ytop:
                if side == 0:
                    nx, ny = -float(step_u), 0.0
                else:
                    nx, ny = 0.0, float(step_v)
                face_shade = ambient + diffuse * max(nx * sx + ny * sy, 0.0)
                for r in range(r_top, ytop):
                    if filled[r]:
                        continue
                    filled[r] = True
                    is_face = r >= r_face and side >= 0 and d_in > 0.0
                    if is_face:
                        dh = d_in
                    else:
                        te = -tan_t[r]
                        dh = (cam_z - zs) / te if te > 1e-9 else d_out
                        dh = min(max(dh, d_in), d_out)
                    rng_m = dh * isec_t[r]
                    zp = cam_z + dh * tan_t[r]
                    _surface_colour(
                        out_rgb, r, c, mat, is_face, floating, face_shade, top_shade, zp, z,
                        (cv + dv * t_in) * res if side == 0 else (cu + du * t_in) * res,
                        style[iv, iu], base[iv, iu], albedo, iv, iu, facade, roof, window,
                        layout, sky, seed, lit_frac,
                    )  # fmt: skip
                    f = 1.0 - math.exp(-rng_m / haze)
                    for ch in range(3):
                        out_rgb[r, c, ch] = out_rgb[r, c, ch] * (1.0 - f) + sky[0, ch] * f
                    out_depth[r, c] = rng_m
                    out_label[r, c] = mat
                ytop = r_top
            # ---- floating crown block [base, z] between d_in and d_out
            if floating:
                _crown(
                    out_rgb, out_depth, out_label, filled, c, iu, iv, z, float(base[iv, iu]),
                    d_in, d_out, cam_z, rows_per_deg, hi, isec_t, albedo, ambient, diffuse, sz,
                    haze, sky, seed,
                )  # fmt: skip
            while ytop > 0 and filled[ytop - 1]:
                ytop -= 1
            # ---- next cell: exact traversal near, one sample per pixel footprint far
            if coarse:
                t_in = t_out
                nu = int(math.floor(cu + du * t_in + 0.5))
                nv = int(math.floor(cv + dv * t_in + 0.5))
                if nv == iv:
                    side = 0
                elif nu == iu:
                    side = 1
                else:
                    side = 0 if abs(du) > abs(dv) else 1
                iu, iv = nu, nv
            elif tmu < tmv:
                iu += step_u
                t_in = tmu
                tmu += tdu
                side = 0
            else:
                iv += step_v
                t_in = tmv
                tmv += tdv
                side = 1
            if not coarse and t_in * pix_rad >= 1.0:
                coarse = True
        # ---- beyond: far ground below the horizon, sky above
        _beyond(
            out_rgb, out_depth, out_label, filled, c, az, hi, elev_t, tan_t, isec_t, cam_z,
            haze, sx, sy, sz, sky,
        )  # fmt: skip


@njit(cache=CACHE, parallel=True)
def bake_albedo_kernel(material, coarse, palette, amplitude, paint_id, seed, out):
    """``out[v, u] = palette[m] * (1 + amp[m] * (0.8 coarse + 0.6 fine))``, fine noise from
    a hash of (u, v, seed); paint cells get a small fixed amplitude."""
    hh, ww = material.shape
    for v in prange(hh):
        for u in range(ww):
            m = material[v, u]
            fine = 2.0 * _hash01(u, v, seed) - 1.0
            a = amplitude[m]
            f = 1.0 + a * (0.8 * coarse[v, u] + 0.35 * fine)
            if m == paint_id:
                f = 1.0 + 0.05 * fine
            for ch in range(3):
                x = palette[m, ch] * f
                out[v, u, ch] = 0 if x < 0 else (255 if x > 255 else np.uint8(x))
