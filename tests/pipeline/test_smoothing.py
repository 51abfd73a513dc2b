"""``rho_track.pipeline.smoothing.frame_modes``: what one frame gives the smoother."""

from __future__ import annotations

import numpy as np

from filters import LikelihoodConfig, VolumeLikelihood
from filters.likelihood import cell_poses
from rho_track.osm.raster import RasterGrid
from rho_track.pipeline.smoothing import ModesConfig, frame_modes


def _two_bumps() -> VolumeLikelihood:
    """A log-probability volume on a 64 m tile: a strong bump at (10, -10) and one 4 nats weaker at
    (40, -40), both 1.5 m wide, facing 0 deg."""
    grid = RasterGrid(0.0, 0.0, 0.5, 128, 128)
    cells = cell_poses(grid, 16)
    vol = np.full(cells.shape[:3], -20.0)
    for (x, y), top in (((10.0, -10.0), 0.0), ((40.0, -40.0), -4.0)):
        d2 = ((cells[..., 0] - x) ** 2 + (cells[..., 1] - y) ** 2) / 1.5**2
        vol = np.maximum(
            vol, top - 0.5 * d2 - 0.5 * (np.minimum(cells[..., 2], 360 - cells[..., 2]) / 20) ** 2
        )
    vol -= np.log(np.exp(vol).sum())  # normalized over the tile, as a scored volume is
    return VolumeLikelihood(vol.astype(np.float32), grid, LikelihoodConfig(temperature=1.0))


def test_a_modes_covariance_grows_as_its_share_of_the_mass_shrinks() -> None:
    """``min_mass``: each mode's covariance is divided by its share of the volume's mass
    (PDA's weighting of a measurement by its association probability), never by less than
    ``min_mass``; off (0), the modes are the volume's own moments."""
    lik = _two_bumps()
    off = frame_modes(ModesConfig(top=2, local=0, temperature=1.0, min_mass=0.0), lik, lik)
    on = frame_modes(ModesConfig(top=2, local=0, temperature=1.0, min_mass=0.05), lik, lik)
    assert len(off) == len(on) == 2
    shares = [float(np.exp(m.log_weight)) for m in lik.modes(2)]  # log of the mass share
    for a, b, share in zip(off, on, shares, strict=True):
        np.testing.assert_allclose(a.pose, b.pose)
        assert 0.0 < share <= 1.0
        np.testing.assert_allclose(b.covariance, a.covariance / max(share, 0.05), rtol=1e-9)
    assert shares[0] > 0.9  # the strong bump holds most of the mass, the weak one ~2 %
    ratio = on[1].covariance[0, 0] / off[1].covariance[0, 0]
    assert 10.0 < ratio <= 20.0, (shares, ratio)  # floored at 5 %
