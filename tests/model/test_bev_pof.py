"""SUM merge geometry, polar projection validity, POF equations, and every preset's
forward + backward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rho_track.model import RhoModel, make_config, readout, sample_volume
from rho_track.model.bev import (
    PolarProjection,
    merge_views,
    merged_radius_cells,
    view_grid_shape,
)
from rho_track.model.configs import PRESETS
from rho_track.model.matching import rotated_templates
from rho_track.model.pof import Fusion, fuse


def _view_masks(cfg, n: int) -> torch.Tensor:
    proj = PolarProjection(cfg)
    w, h = cfg.view_width, cfg.view_height
    f = 0.5 * w / math.tan(math.radians(cfg.view_hfov_deg) / 2)
    K = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    feats = torch.ones(1, 2, h // 4, w // 4)
    depth = torch.zeros(1, cfg.num_depth_bins, h // 4, w // 4)
    _, valid = proj(feats, depth, K[None])
    return valid.expand(n, -1, -1)


def test_view_bev_is_the_fov_triangle() -> None:
    cfg = make_config("tiny")
    valid = _view_masks(cfg, 1)[0].numpy()
    rows, cols = view_grid_shape(cfg)
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    z, x = rows - r, c - cols // 2
    inside = np.abs(x) < z * math.tan(math.radians(60)) + 0.9  # one cell of seam overlap
    outside = np.abs(x) > z * math.tan(math.radians(60)) + 1.1
    assert valid[inside].all() and not valid[outside].any()
    assert valid[0].any() and not valid[z < cfg.depth_min_m / cfg.bev_resolution_m].any()


def test_merged_mask_is_the_equilateral_triangle() -> None:
    cfg = make_config("tiny")
    valid = _view_masks(cfg, 3)
    rows, cols = view_grid_shape(cfg)
    rad = merged_radius_cells(cfg)
    feats = torch.ones(1, 3, 2, rows, cols)
    _, mvalid = merge_views(feats, valid[None], torch.tensor([0.0, 120.0, 240.0]), rad)
    m = mvalid[0].numpy()
    dv, du = np.meshgrid(np.arange(-rad, rad + 1), np.arange(-rad, rad + 1), indexing="ij")
    # inradius depth_max: the three edges are at forward distance 32 cells in directions
    # 0, 120, 240 deg (clockwise from up): distance along direction d = du sin d - dv cos d
    dist = np.max(
        [du * np.sin(np.radians(a)) - dv * np.cos(np.radians(a)) for a in (0, 120, 240)], 0
    )
    near_camera = np.hypot(du, dv) < 1.5  # the camera's own cell: no view sees it
    assert m[(dist < cfg.bev_rows - 1.5) & ~near_camera].all()
    assert not m[dist > cfg.bev_rows + 1.5].any()
    assert rad == 2 * cfg.bev_rows  # corners at depth_max / cos 60


def test_rotating_the_panorama_by_120_permutes_views_and_rotates_the_merged_bev() -> None:
    cfg = make_config("tiny")
    g = torch.Generator().manual_seed(0)
    rows, cols = view_grid_shape(cfg)
    valid = _view_masks(cfg, 3)[None]
    # smooth features so that bilinear resampling commutes with rotation to a small error
    x = torch.randn(3, 4, rows + 24, cols + 24, generator=g)
    for _ in range(3):  # three box filters: a smooth field that bilinear resampling keeps
        x = torch.nn.functional.avg_pool2d(x, 9, 1, 0)
    views = x[None] * valid[:, :, None]
    yaws = torch.tensor([0.0, 120.0, 240.0])
    rad = merged_radius_cells(cfg)
    merged, mval = merge_views(views, valid, yaws, rad)
    # the camera turned 120 deg clockwise: view i now sees what view i + 1 saw
    perm = [1, 2, 0]
    merged_p, mval_p = merge_views(views[:, perm], valid[:, perm], yaws, rad)
    # so the merged BEV in the new heading frame is the old one turned 120 deg anticlockwise
    center = (float(rad), float(rad))
    rot, wrot = rotated_templates(merged, mval, torch.tensor([-120.0]), center, rad)
    # compare away from the seams (rays at 60, 180, 300 deg), where two views' different
    # features are averaged and resampling does not commute with the rotation
    dv, du = torch.meshgrid(
        torch.arange(-rad, rad + 1.0), torch.arange(-rad, rad + 1.0), indexing="ij"
    )
    ang = torch.rad2deg(torch.atan2(du, -dv)) % 360
    seam = (
        torch.stack([((ang - a + 180) % 360 - 180).abs() for a in (60.0, 180.0, 300.0)])
        .min(0)
        .values
    )
    far_from_seam = seam * torch.deg2rad(torch.tensor(1.0)) * torch.hypot(du, dv) > 2.5
    inner = (wrot[0, 0] > 0.99) & mval_p[0] & far_from_seam
    err = (rot[0, 0] - merged_p[0]).abs()[:, inner]
    assert inner.sum() > 0.6 * mval_p.sum()
    assert float(err.max()) < 0.05 * float(merged.abs().max())


def _pof_reference(s_pano, s_1, a, b):
    def lsm(x):
        return x - torch.logsumexp(x.reshape(x.shape[0], -1), 1).view(-1, 1, 1, 1)

    lp = lsm(s_pano)
    prior_uv = torch.logsumexp(lp, dim=1, keepdim=True)
    s1p = (1 - a) * lsm(s_1) + a * prior_uv
    lp1p = lsm(s1p)
    prior_t = torch.logsumexp(lp1p.flatten(2), dim=2)[..., None, None]
    return lsm((1 - b) * lp + b * prior_t)


def test_pof_matches_the_paper_equations_and_trains_alpha_beta() -> None:
    g = torch.Generator().manual_seed(1)
    s_pano, s_1 = torch.randn(2, 2, 8, 5, 6, generator=g)
    fusion = Fusion("pof")
    with torch.no_grad():
        fusion.alpha_logit.fill_(0.3)
        fusion.beta_logit.fill_(-0.7)
    out = fusion(s_pano, s_1)
    ref = _pof_reference(
        s_pano, s_1, torch.sigmoid(torch.tensor(0.3)), torch.sigmoid(torch.tensor(-0.7))
    )
    torch.testing.assert_close(out, ref)
    out[:, 3, 2, 1].sum().backward()
    assert fusion.alpha_logit.grad is not None and fusion.alpha_logit.grad.abs() > 0
    assert fusion.beta_logit.grad is not None and fusion.beta_logit.grad.abs() > 0
    fresh = Fusion("pof")
    assert float(fresh.alpha.detach()) == 0.5 and float(fresh.beta.detach()) == 0.5


def test_fusion_ablations() -> None:
    g = torch.Generator().manual_seed(2)
    s_pano, s_1 = torch.randn(2, 1, 8, 5, 6, generator=g)
    a = b = torch.tensor(0.5)
    none = fuse("none", s_pano, s_1, a, b)
    torch.testing.assert_close(none, torch.log_softmax(s_pano.flatten(1), 1).view_as(s_pano))
    uv = fuse("prior_uv", s_pano, s_1, a, b)
    th = fuse("prior_theta", s_pano, s_1, a, b)
    for v in (none, uv, th):
        assert torch.allclose(v.exp().sum(), torch.tensor(1.0), atol=1e-5)
    # prior_theta keeps the panorama's position marginal shape up to the yaw prior
    assert not torch.allclose(uv, th)


def test_sample_volume_and_readout() -> None:
    vol = torch.full((1, 8, 10, 12), -50.0)
    vol[0, 2, 4, 7] = 0.0
    gt = torch.tensor([[7.0, 4.0, 90.0]])  # k = 2 at K = 8 is 90 deg
    assert float(sample_volume(vol, gt)) == 0.0
    half = float(sample_volume(vol, torch.tensor([[7.5, 4.0, 90.0]])))
    assert half == pytest.approx(-25.0)
    wrap = float(
        sample_volume(
            torch.arange(8.0).view(1, 8, 1, 1).expand(1, 8, 2, 2), torch.tensor([[0.0, 0.0, 337.5]])
        )
    )
    assert wrap == pytest.approx(3.5)  # halfway between bin 7 (7.0) and bin 0 (0.0)
    est = readout(torch.log_softmax(vol.flatten(), 0).view_as(vol))
    torch.testing.assert_close(est, gt, atol=1e-3, rtol=0)


def test_sample_volume_equals_a_per_corner_reference_with_gradients() -> None:
    """The one-gather interpolation against the definition written corner by corner
    (values and gradients, borders and the yaw wrap included)."""
    g = torch.Generator().manual_seed(4)
    vol = torch.randn(3, 8, 6, 7, generator=g, dtype=torch.float64)
    uvy = torch.tensor([[2.3, 4.7, 100.0], [6.0, 5.0, 350.0], [-1.0, 0.4, -30.0]], dtype=vol.dtype)

    def reference(v: torch.Tensor) -> torch.Tensor:
        out = []
        for (u, r, yaw), vi in zip(uvy.tolist(), v, strict=True):
            u, r = min(max(u, 0.0), 6.0), min(max(r, 0.0), 5.0)
            kf = (yaw % 360.0) * 8 / 360.0
            acc = vi.new_zeros(())
            for kk, wk in ((math.floor(kf), 1 - kf % 1), (math.floor(kf) + 1, kf % 1)):
                for rr, wr in ((math.floor(r), 1 - r % 1), (min(math.floor(r) + 1, 5), r % 1)):
                    for uu, wu in ((math.floor(u), 1 - u % 1), (min(math.floor(u) + 1, 6), u % 1)):
                        acc = acc + wk * wr * wu * vi[kk % 8, rr, uu]
            out.append(acc)
        return torch.stack(out)

    a = vol.clone().requires_grad_(True)
    b = vol.clone().requires_grad_(True)
    got, want = sample_volume(a, uvy), reference(b)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    (got * torch.tensor([1.0, -2.0, 3.0], dtype=vol.dtype)).sum().backward()
    (want * torch.tensor([1.0, -2.0, 3.0], dtype=vol.dtype)).sum().backward()
    torch.testing.assert_close(a.grad, b.grad, rtol=0, atol=1e-12)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_runs_forward_and_backward(preset) -> None:
    small = {"view_width": 64, "view_height": 48, "tile_half_size_m": 12.0, "depth_max_m": 8.0}
    if preset == "paper":
        small.update(map_channels=(16, 32), latent_dim=32)
    cfg = make_config(preset, small)
    torch.manual_seed(0)
    model = RhoModel(cfg)
    n = model.num_views
    f = 0.5 * 64 / math.tan(math.radians(cfg.view_hfov_deg) / 2)
    K = torch.tensor([[f, 0, 31.5], [0, f, 23.5], [0, 0, 1.0]]).expand(2, n, 3, 3)
    data = {
        "views": torch.randint(0, 255, (2, n, 3, 48, 64), dtype=torch.uint8),
        "K": K,
        "map": torch.randint(0, 4, (2, 3, cfg.tile_size_px, cfg.tile_size_px)),
    }
    out = model(data, num_rotations=8)
    assert out["log_probs"].shape == (2, 8, cfg.tile_size_px, cfg.tile_size_px)
    loss = model.loss(out, torch.tensor([[20.0, 24.0, 10.0], [30.0, 12.0, 300.0]]))
    loss.backward()
    assert torch.isfinite(loss)
    grads = [p.grad for p in model.image_encoder.parameters()]
    assert any(g_ is not None and g_.abs().sum() > 0 for g_ in grads)
    assert any(
        p.grad is not None and p.grad.abs().sum() > 0 for p in model.map_encoder.parameters()
    )


def test_strict_configs() -> None:
    from rho_track.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown config key"):
        make_config("tiny", ["num_viewz=4"])
    with pytest.raises(ConfigError, match="unknown model preset"):
        make_config("huge")
    cfg = make_config("tiny", ["num_views=4", "fusion=prior_uv"])
    assert cfg.num_views == 4 and cfg.view_hfov_deg == 90.0 and cfg.fusion == "prior_uv"
