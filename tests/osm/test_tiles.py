from __future__ import annotations

import numpy as np
import pytest

from rho_track.errors import TileError
from rho_track.osm import load_map


@pytest.fixture(scope="module")
def bavaria():
    return load_map("bavaria_small")


def _brute_force_tile(m, x: float, y: float, half: float) -> np.ndarray:
    """Reference: read each tile pixel's world centre off the canvas by nearest pixel."""
    n = round(2 * half / m.grid.resolution)
    out = np.zeros((3, n, n), np.uint8)
    t = m.tile(x, y, half)
    for v in range(n):
        for u in range(n):
            wx, wy = t.grid.pixel_to_world((u, v))
            cu, cv = np.round(m.grid.world_to_pixel((wx, wy))).astype(int)
            if 0 <= cu < m.grid.width and 0 <= cv < m.grid.height:
                out[:, v, u] = m.canvas[:, cv, cu]
    return out


@pytest.mark.parametrize("where", ["centre", "corner"])
def test_tile_matches_brute_force_and_pads_with_zeros(bavaria, where) -> None:
    m = bavaria
    _xmin, ymin, xmax, _ymax = m.grid.extent
    x, y = (0.3, -0.7) if where == "centre" else (xmax - 3.2, ymin + 2.9)
    t = m.tile(x, y, 16.0)
    assert t.raster.shape == (3, 64, 64) and t.raster.dtype == np.uint8
    np.testing.assert_array_equal(t.raster, _brute_force_tile(m, x, y, 16.0))
    if where == "corner":
        assert not t.raster[:, :, -10:].any() and not t.raster[:, -10:, :].any()


def test_tile_centre_is_within_half_a_pixel(bavaria) -> None:
    rng = np.random.default_rng(0)
    xmin, ymin, xmax, ymax = bavaria.grid.extent
    for x, y in zip(rng.uniform(xmin, xmax, 20), rng.uniform(ymin, ymax, 20), strict=True):
        t = bavaria.tile(x, y, 32.0)
        uv = t.grid.world_to_pixel((x, y))
        assert t.size == 128
        assert np.all(np.abs(uv - 64.0) <= 0.5 + 1e-9)
        np.testing.assert_allclose(t.grid.pixel_to_world(uv), (x, y), atol=1e-9)


@pytest.mark.parametrize(("x", "y"), [(1e4, 0.0), (0.0, -1e4), (float("nan"), 0.0)])
def test_tile_centre_outside_the_map_raises(bavaria, x, y) -> None:
    with pytest.raises(TileError, match=r"bavaria_small\.osm"):
        bavaria.tile(x, y, 32.0)
