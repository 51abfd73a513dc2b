"""Image variations of the RHO paper's robustness study, behind one interface.

Every variation is an object with ``name`` and ``apply(image, rng, depth=None) -> image``:
RGB ``[H x W x 3]`` uint8 in, the same shape out, randomness only from ``rng`` (a
``numpy.random.Generator``), the input never modified. ``depth`` is an optional
``[H x W]`` range map in metres (``inf`` for sky), as the synthetic renderer produces. A
learned generator (the paper used an image-editing diffusion model) plugs in by
implementing the same protocol and calling ``register``.

- ``clean``: the image itself.
- ``oe`` / ``ue``: brightness x2.5 / x0.25 (over- and under-exposure), as in the paper.
- ``mb``: motion blur, OpenCV ``filter2D`` with a horizontal 10-pixel box kernel (the
  paper's kernel size 10).
- ``fog``: Koschmieder's law I = J t + A (1 - t), t = exp(-beta d), beta = 3.912 / V with a
  seeded meteorological visibility V (60-200 m) and airlight A; d from ``depth``, or, with
  no depth, from a ground-plane guess (rows below the middle at a 2.3 m camera height,
  rows above far away) for gravity-aligned images whose middle row is the horizon.
- ``rain``: overcast dimming and desaturation, wet (darker, glossier) ground below the
  horizon, a light veil of rain haze (Koschmieder with V = 300-800 m), and seeded streaks
  slanted by a common wind, motion-blurred along their fall.
- ``snow``: a colder, brighter, lower-contrast scene, ground below the horizon whitened
  towards snow cover, haze (V = 150-400 m), and seeded flakes of sizes spread with their
  distance, blurred.
- ``night``: an exponential fall-off of light to a few percent with a blue shift (Purkinje),
  a dark sky, seeded lamps glowing where there is structure (depth 5-60 m when known) with
  lit pools below them, then sensor noise as at high gain (shot noise ~ sqrt(signal) +
  read noise).

``edge_overlap`` measures structure kept: the boundary F-measure between Canny edges of
two images with a 2-pixel tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from rho_track.errors import ConfigError

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]

ABOVE_HORIZON_GUESS_M = 40.0
NAMES: tuple[str, ...] = ("clean", "rain", "snow", "fog", "night", "oe", "ue", "mb")


class Variation(Protocol):
    @property
    def name(self) -> str: ...

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8: ...


def _check(image: U8) -> NDArray[np.float32]:
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ConfigError(f"variations take RGB [H x W x 3] uint8 images, got {a.dtype} {a.shape}")
    return a.astype(np.float32)


def _out(x: NDArray[np.floating]) -> U8:
    out: U8 = np.clip(x, 0.0, 255.0).astype(np.uint8)
    return out


def _depth_or_guess(shape: tuple[int, ...], depth: F32 | None) -> F32:
    """Depth (m) per pixel; without one, a flat ground seen from 2.3 m below the middle
    row and ``ABOVE_HORIZON_GUESS_M`` above it (structure or sky alike)."""
    h, w = shape[:2]
    if depth is not None:
        d = np.asarray(depth, np.float32)
        if d.shape != (h, w):
            raise ConfigError(f"depth {d.shape} does not match the image {(h, w)}")
        return d
    rows = np.arange(h, dtype=np.float32)
    below = (rows + 0.5 - h / 2) / (h / 2)  # 0 at the middle row, 1 at the bottom
    elev = np.radians(90.0 * np.clip(below, 1e-3, 1.0))
    d_row = np.where(below > 0, 2.3 / np.sin(elev), ABOVE_HORIZON_GUESS_M).astype(np.float32)
    return np.broadcast_to(d_row[:, None], (h, w)).astype(np.float32)


def _ground_weight(h: int, w: int) -> F32:
    """0 above the horizon (the middle row), ramping to 1 a tenth of the height below it."""
    rows = (np.arange(h, dtype=np.float32) + 0.5 - h / 2) / (0.1 * h)
    return np.broadcast_to(np.clip(rows, 0, 1)[:, None, None], (h, w, 1)).astype(np.float32)


def koschmieder(
    img: F32, depth: F32, visibility_m: float, airlight: F32 | np.floating | float
) -> F32:
    """I = J t + A (1 - t), t = exp(-3.912 d / V); sky (inf depth) becomes airlight."""
    t = np.exp(-3.912 / visibility_m * np.nan_to_num(depth, posinf=1e6))[..., None]
    out: F32 = (img * t + airlight * (1.0 - t)).astype(np.float32)
    return out


@dataclass(frozen=True)
class Clean:
    name: str = "clean"

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        _check(image)
        return np.array(image, copy=True)


@dataclass(frozen=True)
class Exposure:
    name: str
    gain: float

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        return _out(_check(image) * self.gain)


@dataclass(frozen=True)
class MotionBlur:
    name: str = "mb"
    kernel: int = 10

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        _check(image)
        k = np.zeros((self.kernel, self.kernel), np.float32)
        k[self.kernel // 2, :] = 1.0 / self.kernel
        out = cv2.filter2D(np.asarray(image), -1, k, borderType=cv2.BORDER_REFLECT)
        return np.asarray(out, np.uint8)


@dataclass(frozen=True)
class Fog:
    name: str = "fog"
    visibility_m: tuple[float, float] = (60.0, 200.0)

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        img = _check(image)
        v = float(rng.uniform(*self.visibility_m))
        air = np.float32(rng.uniform(200.0, 235.0)) * np.array([0.98, 1.0, 1.02], np.float32)
        return _out(koschmieder(img, _depth_or_guess(img.shape, depth), v, air))


def _streaks(
    h: int, w: int, rng: np.random.Generator, n: int, length: tuple[float, float], angle: float
) -> F32:
    """A layer of thin slanted lines (rain), values 0..1."""
    layer = np.zeros((h, w), np.float32)
    x = rng.uniform(0, w, n)
    y = rng.uniform(0, h, n)
    ln = rng.uniform(*length, n) * h / 512
    a = np.radians(angle + rng.normal(0, 2.0, n))
    inten = rng.uniform(0.3, 1.0, n)
    x2, y2 = x + ln * np.sin(a), y + ln * np.cos(a)
    for i in range(n):
        p1 = (round(x[i] * 16), round(y[i] * 16))
        p2 = (round(x2[i] * 16), round(y2[i] * 16))
        cv2.line(layer, p1, p2, float(inten[i]), 1, cv2.LINE_AA, 4)
    return np.asarray(cv2.GaussianBlur(layer, (0, 0), 0.6), np.float32)


@dataclass(frozen=True)
class Rain:
    name: str = "rain"
    streaks_per_mpx: tuple[float, float] = (2500.0, 6000.0)

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        img = _check(image)
        h, w = img.shape[:2]
        grey = img.mean(axis=2, keepdims=True)
        img = 0.7 * (0.6 * img + 0.4 * grey)  # overcast: dimmer, desaturated
        g = _ground_weight(h, w)
        wet = 0.65 * img + 0.12 * cv2.GaussianBlur(img, (0, 0), 3.0)  # darker, glossy
        img = img * (1 - g) + wet * g
        air = np.float32(rng.uniform(150, 180)) * np.array([0.97, 1.0, 1.04], np.float32)
        img = koschmieder(img, _depth_or_guess(img.shape, depth), float(rng.uniform(300, 800)), air)
        n = int(rng.uniform(*self.streaks_per_mpx) * h * w / 1e6)
        layer = _streaks(h, w, rng, n, (12.0, 40.0), float(rng.uniform(-15, 15)))
        img = img + 80.0 * layer[..., None]
        return _out(img)


@dataclass(frozen=True)
class Snow:
    name: str = "snow"
    flakes_per_mpx: tuple[float, float] = (1500.0, 4000.0)

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        img = _check(image)
        h, w = img.shape[:2]
        grey = img.mean(axis=2, keepdims=True)
        img = 0.5 * img + 0.5 * grey  # washed out
        img = img * np.array([0.95, 0.98, 1.05], np.float32) * 0.85 + 30.0
        g = _ground_weight(h, w) * np.float32(rng.uniform(0.45, 0.7))
        snow = 210.0 + 0.25 * (img - img.mean())  # white cover keeping a little texture
        img = img * (1 - g) + snow * g
        air = np.float32(rng.uniform(205, 230))
        img = koschmieder(img, _depth_or_guess(img.shape, depth), float(rng.uniform(150, 400)), air)
        n = int(rng.uniform(*self.flakes_per_mpx) * h * w / 1e6)
        layer = np.zeros((h, w), np.float32)
        xs, ys = rng.uniform(0, w, n), rng.uniform(0, h, n)
        rad = np.exp(rng.uniform(np.log(0.6), np.log(3.5), n)) * h / 512
        val = rng.uniform(0.5, 1.0, n)
        for i in range(n):
            c = (round(xs[i] * 16), round(ys[i] * 16))
            cv2.circle(layer, c, max(1, round(rad[i] * 16)), float(val[i]), -1, cv2.LINE_AA, 4)
        layer = np.asarray(cv2.GaussianBlur(layer, (0, 0), 0.8), np.float32)
        img = img * (1 - 0.9 * layer[..., None]) + 245.0 * 0.9 * layer[..., None]
        return _out(img)


@dataclass(frozen=True)
class Night:
    name: str = "night"
    lamps_per_mpx: tuple[float, float] = (20.0, 60.0)

    def apply(self, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
        img = _check(image) / 255.0
        h, w = img.shape[:2]
        level = float(rng.uniform(0.12, 0.2))
        img = img**1.2 * level * np.array([0.75, 0.85, 1.15], np.float32)  # Purkinje shift
        d = _depth_or_guess(img.shape, depth)
        sky = ~np.isfinite(d) if depth is not None else np.zeros(d.shape, bool)
        img[sky] = img[sky] * 0.3 + np.array([0.01, 0.012, 0.03], np.float32)
        # lamps: glows at seeded spots on structure above the horizon, pools below them
        glow = np.zeros((h, w), np.float32)
        cand_r = np.arange(int(0.28 * h), int(0.48 * h))
        n = int(rng.uniform(*self.lamps_per_mpx) * h * w / 1e6) + 1
        rs = rng.choice(cand_r, n)
        cs = rng.integers(0, w, n)
        for r, c in zip(rs, cs, strict=True):
            dd = float(d[min(int(r) + int(0.05 * h), h - 1), c])
            if depth is not None and not (5.0 <= dd <= 60.0):
                continue
            scale = 1.0 if not np.isfinite(dd) else float(np.clip(15.0 / max(dd, 1.0), 0.3, 2.0))
            rad = max(1.0, 2.0 * scale * h / 512)
            cv2.circle(glow, (int(c), int(r)), round(rad * 6), 0.25, -1, cv2.LINE_AA)
            cv2.circle(glow, (int(c), int(r)), round(rad * 1.5), 3.0, -1, cv2.LINE_AA)
            py, px = min(int(r + 0.12 * h * scale), h - 1), int(c)
            axes = (round(18 * scale * h / 512), round(5 * scale * h / 512))
            cv2.ellipse(glow, (px, py), axes, 0, 0, 360, 0.12, -1, cv2.LINE_AA)
        glow = np.asarray(cv2.GaussianBlur(glow, (0, 0), max(1.0, 3.0 * h / 512)), np.float32)
        lamp = np.array([1.0, 0.8, 0.5], np.float32)
        img = img + glow[..., None] * lamp * (0.3 + img * 4.0) + glow[..., None] * lamp * 0.15
        # high-gain sensor noise: shot noise ~ sqrt(signal), read noise
        gain = 1.0 / level
        sigma = np.sqrt(np.maximum(img, 0.0) / (gain * 1000.0) + 0.004**2)
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * sigma.astype(np.float32)
        return _out(img * 255.0)


_REGISTRY: dict[str, Variation] = {}


def register(variation: Variation) -> None:
    """Make a variation available by its name (e.g. a learned generator)."""
    _REGISTRY[variation.name] = variation


for _v in (
    Clean(),
    Rain(),
    Snow(),
    Fog(),
    Night(),
    Exposure("oe", 2.5),
    Exposure("ue", 0.25),
    MotionBlur(),
):
    register(_v)


def get(name: str) -> Variation:
    """The variation called ``name``; ConfigError for unknown names."""
    if name not in _REGISTRY:
        raise ConfigError(f"unknown variation {name!r}; one of {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def apply(name: str, image: U8, rng: np.random.Generator, depth: F32 | None = None) -> U8:
    """``get(name).apply(image, rng, depth)``."""
    return get(name).apply(image, rng, depth)


def parse_names(spec: str) -> tuple[str, ...]:
    """``"all"`` or a comma-separated list of variation names (as the CLI takes them) ->
    the names; an unknown or empty list raises ConfigError naming the known ones."""
    if spec == "all":
        return NAMES
    picked = tuple(v for v in spec.split(",") if v)
    unknown = [v for v in picked if v not in NAMES]
    if unknown or not picked:
        raise ConfigError(f"unknown variations {unknown or spec!r} (known: {', '.join(NAMES)})")
    return picked


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def edge_map(image: U8) -> NDArray[np.bool_]:
    """Canny edges (thresholds 40 / 100) of the grey image after a Gaussian blur (sigma
    1.5 px, so sensor noise is not structure) and a contrast stretch between its 1st and
    99th percentiles (so a global change of exposure, as at night, does not change which
    edges count)."""
    g = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32)
    g = np.asarray(cv2.GaussianBlur(g, (0, 0), 1.5), np.float32)
    lo, hi = np.percentile(g, (1, 99))
    g8 = np.clip((g - lo) / max(hi - lo, 1.0) * 255.0, 0, 255).astype(np.uint8)
    return np.asarray(cv2.Canny(g8, 40, 100) > 0)


def edge_overlap(a: U8, b: U8, tolerance_px: int = 2) -> float:
    """Boundary F-measure between the edges of ``a`` and ``b``: harmonic mean of the
    fraction of a's edge pixels within ``tolerance_px`` of b's edges and vice versa."""
    ea, eb = edge_map(a), edge_map(b)
    if not ea.any() or not eb.any():
        return 0.0
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tolerance_px + 1,) * 2)
    da = cv2.dilate(ea.astype(np.uint8), k) > 0
    db = cv2.dilate(eb.astype(np.uint8), k) > 0
    recall = float((ea & db).sum() / ea.sum())
    precision = float((eb & da).sum() / eb.sum())
    return 0.0 if recall + precision == 0 else 2 * recall * precision / (recall + precision)
