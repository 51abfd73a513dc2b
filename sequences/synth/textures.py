"""Seeded ground textures: albedo = material colour x multi-scale value noise.

Value noise is white noise at a coarse lattice, upsampled bicubically (cv2.resize), summed
over octaves. Each material gets its own seeded tint per world and a noise amplitude that
suits it (grass and forest floor mottled, asphalt almost uniform, paint clean).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from sequences.synth._kernels import bake_albedo_kernel
from sequences.synth.world import BASE_COLOURS, M_MARKING, N_MATERIALS, World

# Relative noise amplitude per material (0 = flat colour).
# bare road mark swalk path cycle grass park forest water parking play bldg trunk crown post
# fence wall hedge clutter
NOISE_AMPLITUDE: NDArray[np.float32] = np.array(
    [
        *(0.10, 0.06, 0.03, 0.08, 0.10, 0.06, 0.20, 0.20, 0.25, 0.08),
        *(0.06, 0.12, 0.05, 0.10, 0.20, 0.05, 0.08, 0.08, 0.20, 0.05),
    ],
    np.float32,
)
assert len(NOISE_AMPLITUDE) == N_MATERIALS


def value_noise(
    shape: tuple[int, int], rng: np.random.Generator, cells: tuple[float, ...] = (64.0, 16.0, 4.0)
) -> NDArray[np.float32]:
    """Zero-mean, roughly unit-std noise of ``shape``: one octave per lattice period in
    ``cells`` (pixels), weights halving from the coarsest."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    total = 0.0
    for k, period in enumerate(cells):
        gh, gw = max(2, int(np.ceil(h / period)) + 1), max(2, int(np.ceil(w / period)) + 1)
        lat = rng.standard_normal((gh, gw), dtype=np.float32)
        up = cv2.resize(lat, (int(gw * period), int(gh * period)), interpolation=cv2.INTER_CUBIC)
        wgt = 0.5**k
        out += wgt * up[:h, :w]
        total += wgt**2
    out /= np.float32(np.sqrt(total))
    return out


def bake_albedo(w: World, rng: np.random.Generator) -> None:
    """Fill ``w.albedo`` from ``w.material`` with seeded tints and textures (in place).
    Objects drawn later set their own colours."""
    tint = rng.uniform(0.9, 1.1, (N_MATERIALS, 1)).astype(np.float32)
    palette = (BASE_COLOURS * tint).astype(np.float32)  # [M x 3]
    coarse = value_noise(w.material.shape, rng)
    seed = int(rng.integers(0, 2**31 - 1))
    bake_albedo_kernel(w.material, coarse, palette, NOISE_AMPLITUDE, M_MARKING, seed, w.albedo)
