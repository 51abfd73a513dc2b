"""Exhaustive matching against a float64 brute-force reference, rotation equivariance,
direct pose scoring, and the tiny model's matching against a direct reference
(tests/model/reference_matching.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rho_track.errors import ConfigError
from rho_track.model.matching import exhaustive_scores, rotated_templates, score_poses
from tests.model import reference_matching


def _bilinear(a: np.ndarray, r: float, q: float) -> np.ndarray:
    """Bilinear sample of a [C,H,W] array at (row r, col q), zero outside."""
    c, h, w = a.shape
    r0, q0 = math.floor(r), math.floor(q)
    out = np.zeros(c)
    for rr, wr in ((r0, 1 - (r - r0)), (r0 + 1, r - r0)):
        for qq, wq in ((q0, 1 - (q - q0)), (q0 + 1, q - q0)):
            if 0 <= rr < h and 0 <= qq < w:
                out += wr * wq * a[:, rr, qq]
    return out


def _reference(fm, fb, valid, k_rot, rc, rad):
    """Independent float64 implementation of the definition in matching.py."""
    b, c, h, w = fm.shape
    out = np.zeros((b, k_rot, h, w))
    for bi in range(b):
        src = np.concatenate([fb[bi] * valid[bi], valid[bi][None].astype(float)])
        for k in range(k_rot):
            th = math.radians(k * 360.0 / k_rot)
            tmpl = np.zeros((c + 1, 2 * rad + 1, 2 * rad + 1))
            for dv in range(-rad, rad + 1):
                for du in range(-rad, rad + 1):
                    right = du * math.cos(th) + dv * math.sin(th)
                    fwd = du * math.sin(th) - dv * math.cos(th)
                    tmpl[:, dv + rad, du + rad] = _bilinear(src, rc[0] - fwd, rc[1] + right)
            padded = np.pad(fm[bi], ((0, 0), (rad, rad), (rad, rad)))
            for v in range(h):
                for u in range(w):
                    win = padded[:, v : v + 2 * rad + 1, u : u + 2 * rad + 1]
                    out[bi, k, v, u] = (win * tmpl[:c]).sum() / max(tmpl[c].sum(), 1.0)
    return out


@pytest.mark.parametrize("pinhole", [True, False])
def test_exhaustive_scores_equal_brute_force(pinhole) -> None:
    g = torch.Generator().manual_seed(0)
    b, c, h, w, k = 2, 3, 14, 17, 8
    hb, wb = (5, 9) if pinhole else (9, 9)
    fm = torch.randn(b, c, h, w, generator=g, dtype=torch.float64)
    fb = torch.randn(b, c, hb, wb, generator=g, dtype=torch.float64)
    valid = torch.rand(b, hb, wb, generator=g) > 0.3
    rc = (hb, wb // 2) if pinhole else (4, 4)
    rad = 5 if pinhole else 4
    got = exhaustive_scores(fm, fb, valid, k, None if pinhole else rc, rad).numpy()
    ref = _reference(fm.numpy(), fb.numpy(), valid.numpy(), k, rc, rad)
    assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-5


def test_float32_matches_float64() -> None:
    g = torch.Generator().manual_seed(1)
    fm = torch.randn(1, 8, 40, 40, generator=g, dtype=torch.float64)
    fb = torch.randn(1, 8, 12, 25, generator=g, dtype=torch.float64)
    valid = torch.ones(1, 12, 25, dtype=torch.bool)
    ref = exhaustive_scores(fm, fb, valid, 16)
    got = exhaustive_scores(fm.float(), fb.float(), valid, 16).double()
    assert float((got - ref).abs().max() / ref.abs().max()) < 1e-5


def _inputs(seed: int, b: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Seeded float64 map features ``[b, 4, h, w]``, a 6 x 11 BEV and its valid mask."""
    g = torch.Generator().manual_seed(seed)
    fm = torch.randn(b, 4, h, w, generator=g, dtype=torch.float64)
    fb = torch.randn(b, 4, 6, 11, generator=g, dtype=torch.float64)
    return fm, fb, torch.rand(b, 6, 11, generator=g) > 0.2


def test_rotating_the_map_by_90_degrees_shifts_the_volume_by_k_over_4() -> None:
    k = 16
    fm, fb, valid = _inputs(2, 1, 24, 24)
    s = exhaustive_scores(fm, fb, valid, k)
    # the map turned 90 deg clockwise: a camera heading theta now heads theta + 90
    fm_cw = torch.rot90(fm, -1, dims=(-2, -1))
    s_cw = exhaustive_scores(fm_cw, fb, valid, k)
    expected = torch.rot90(torch.roll(s, k // 4, dims=1), -1, dims=(-2, -1))
    torch.testing.assert_close(s_cw, expected, rtol=1e-9, atol=1e-9)


def test_score_poses_equals_the_volume_at_grid_poses() -> None:
    k = 16
    fm, fb, valid = _inputs(3, 2, 20, 22)
    vol = exhaustive_scores(fm, fb, valid, k)
    rng = np.random.default_rng(0)
    ks, vs, us = rng.integers(0, k, 30), rng.integers(0, 20, 30), rng.integers(0, 22, 30)
    poses = torch.tensor(np.stack([us, vs, ks * 360.0 / k], -1), dtype=torch.float64)
    got = score_poses(fm, fb, valid, poses[None].expand(2, -1, -1), chunk=7)
    ref = vol[:, ks, vs, us]
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-9)


def test_score_poses_is_continuous_between_grid_poses() -> None:
    g = torch.Generator().manual_seed(4)
    fm = torch.nn.functional.avg_pool2d(torch.randn(1, 4, 44, 44, generator=g), 5, 1, 2)
    fb = torch.randn(1, 4, 6, 11, generator=g)
    valid = torch.ones(1, 6, 11, dtype=torch.bool)
    u = torch.linspace(10, 11, 11)
    poses = torch.stack([u, torch.full_like(u, 12.0), torch.full_like(u, 30.0)], -1)[None]
    s = score_poses(fm, fb, valid, poses)[0]
    assert float((s[1:] - s[:-1]).abs().max()) < 0.2 * float(s.abs().max() + 1e-6) + 0.05


def test_quadrant_templates_are_exact_rotations() -> None:
    g = torch.Generator().manual_seed(5)
    fb = torch.randn(1, 3, 6, 11, generator=g)
    valid = torch.ones(1, 6, 11, dtype=torch.bool)
    t, _ = rotated_templates(fb, valid, torch.tensor([20.0, 110.0]), (6, 5), 6)
    torch.testing.assert_close(t[:, 1], torch.rot90(t[:, 0], -1, dims=(-2, -1)), atol=1e-5, rtol=0)


def test_bad_rotation_count() -> None:
    with pytest.raises(ConfigError):
        exhaustive_scores(
            torch.zeros(1, 1, 4, 4),
            torch.zeros(1, 1, 2, 3),
            torch.ones(1, 2, 3, dtype=torch.bool),
            6,
        )


def test_precomputed_map_spectra_give_the_same_scores() -> None:
    from rho_track.model.matching import fft_size, map_spectra

    g = torch.Generator().manual_seed(6)
    fm = torch.randn(1, 4, 30, 30, generator=g)
    fb = torch.randn(1, 4, 6, 11, generator=g)
    valid = torch.ones(1, 6, 11, dtype=torch.bool)
    spectra = map_spectra(fm, fft_size(30, 30, 6))
    torch.testing.assert_close(
        exhaustive_scores(fm, fb, valid, 8, spectra=spectra), exhaustive_scores(fm, fb, valid, 8)
    )
    with pytest.raises(ConfigError, match="spectra"):
        exhaustive_scores(fm, fb, valid, 8, spectra=map_spectra(fm, 64))


def test_templates_sampled_only_under_valid_cells_equal_the_dense_sampling() -> None:
    """Template pixels with no valid BEV cell under them are skipped; values and gradients
    equal sampling the whole square (triangular masks that differ across the batch)."""
    from rho_track.model.matching import _sample_templates

    g = torch.Generator().manual_seed(9)
    hb, wb, rc, rad = 8, 13, (8, 6), 10
    rows, cols = torch.meshgrid(torch.arange(hb), torch.arange(wb), indexing="ij")
    tri = (cols - 6).abs() <= (hb - rows)  # a pinhole BEV's triangle
    valid = torch.stack([tri, tri & (rows > 2)])
    fb = torch.randn(2, 3, hb, wb, generator=g, dtype=torch.float64, requires_grad=True)
    angles = torch.tensor([0.0, 17.0, 45.0, 80.0], dtype=torch.float64)
    feats, weight = _sample_templates(fb, valid, angles, rc, rad, flip=True)
    dense, dense_w = _sample_templates(fb, valid, angles, rc, rad, flip=True, dense=True)
    assert torch.equal(weight, dense_w)
    assert torch.equal(feats, dense)
    inside = float((weight > 0).any(dim=0).double().mean())
    assert 0.1 < inside < 0.7  # the sparse path ran, and skipped most of the square
    cot = torch.randn(feats.shape, generator=g, dtype=torch.float64)
    (ga,) = torch.autograd.grad(feats, fb, cot)
    (gb,) = torch.autograd.grad(dense, fb, cot)
    torch.testing.assert_close(ga, gb, rtol=1e-12, atol=1e-12)
    assert float(ga.abs().max()) > 1e-3


def test_templates_made_once_serve_every_tile_with_the_brute_force_scores() -> None:
    """One frame's templates matched on several tiles (two sizes, one tile twice): each
    volume is the independent reference's, and the template spectra are computed once per
    FFT size and then reused, which changes no bit of the scores."""
    from rho_track.model.matching import correlate, fft_size, make_templates

    g = torch.Generator().manual_seed(8)
    fb = torch.randn(1, 3, 5, 9, generator=g, dtype=torch.float64)
    valid = torch.rand(1, 5, 9, generator=g) > 0.2
    tiles = [torch.randn(1, 3, *hw, generator=g, dtype=torch.float64) for hw in ((12, 12), (9, 14))]
    tmpl = make_templates(fb, valid, 8, cache=True)
    rc, rad = (5, 4), tmpl.radius
    with torch.no_grad():
        first = [correlate(fm, tmpl) for fm in tiles]
        cached = dict(tmpl._spectra)
        again = [correlate(fm, tmpl) for fm in tiles]
    assert set(cached) == {fft_size(12, 12, rad), fft_size(9, 14, rad)}
    assert all(tmpl._spectra[n] is cached[n] for n in cached)  # reused, not recomputed
    for fm, a, b in zip(tiles, first, again, strict=True):
        assert torch.equal(a, b)
        np.testing.assert_allclose(
            a.numpy(), _reference(fm.numpy(), fb.numpy(), valid.numpy(), 8, rc, rad), atol=1e-9
        )
    # with autograd the spectra are never kept (they would hold the graph)
    fb.requires_grad_(True)
    live = make_templates(fb, valid, 8, cache=True)
    correlate(tiles[0], live, fft_backward=False).sum().backward()
    assert not live._spectra and fb.grad is not None


def _random_views(model, b: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Random uint8 views ``[B,N,3,h,w]`` of the model's size and their intrinsics."""
    cfg = model.cfg
    n, h, w = cfg.num_views, cfg.view_height, cfg.view_width
    views = torch.randint(0, 255, (b, n, 3, h, w), dtype=torch.uint8)
    f = 0.5 * w / math.tan(math.radians(cfg.view_hfov_deg) / 2)
    return views, torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]]).expand(b, n, 3, 3)


def test_model_templates_made_once_give_the_same_volumes_and_check_k() -> None:
    from rho_track.model import RhoModel, make_config

    torch.manual_seed(3)
    model = RhoModel(make_config("tiny")).eval()
    cfg = model.cfg
    views, k_mat = _random_views(model, 1)
    rasters = [torch.randint(0, 4, (1, 3, s, s)) for s in (cfg.tile_size_px, 96)]
    with torch.inference_mode():
        f_bev, valid = model.encode_views(views, k_mat)
        tmpl = model.templates(f_bev, valid, 16, cache=True)
        for raster in rasters:
            f_map = model.map_encoder(raster)
            fresh = model.match(f_bev, valid, f_map, 16)
            reused = model.match(f_bev, valid, f_map, templates=tmpl)
            for key in ("log_probs", "scores_pano", "scores_pinhole"):
                assert torch.equal(fresh[key], reused[key]), key
        with pytest.raises(ConfigError, match="K = 16 given, K = 32 asked"):
            model.match(f_bev, valid, f_map, 32, templates=tmpl)


@pytest.mark.parametrize("pinhole", [True, False])
def test_fft_backward_passes_gradcheck_and_equals_autograd(pinhole) -> None:
    """The custom backward (_FftCorrelation) against numerical derivatives (gradcheck,
    float64) and against autograd through the forward's FFTs, on a non-square map whose
    rotated quadrants have swapped sides, with and without precomputed map spectra."""
    from rho_track.model.matching import default_template_radius, fft_size, map_spectra

    g = torch.Generator().manual_seed(1)
    b, c, h, w, k = 2, 3, 13, 10, 8
    hb, wb = (5, 7) if pinhole else (7, 7)
    rc = (hb, wb // 2) if pinhole else (3, 3)
    fm = torch.randn(b, c, h, w, generator=g, dtype=torch.float64, requires_grad=True)
    fb = torch.randn(b, c, hb, wb, generator=g, dtype=torch.float64, requires_grad=True)
    valid = torch.rand(b, hb, wb, generator=g) > 0.2

    def fft(m, t):
        return exhaustive_scores(m, t, valid, k, rc, fft_backward=True)

    # fast mode: a random projection u^T J v, analytic against numerical (the full
    # Jacobian costs one backward per output: minutes; autograd is compared below in full)
    assert torch.autograd.gradcheck(fft, (fm, fb), eps=1e-6, atol=1e-8, fast_mode=True)
    cot = torch.randn(b, k, h, w, generator=g, dtype=torch.float64)
    ref = torch.autograd.grad(
        exhaustive_scores(fm, fb, valid, k, rc, fft_backward=False), (fm, fb), cot
    )
    got = torch.autograd.grad(fft(fm, fb), (fm, fb), cot)
    spectra = map_spectra(fm, fft_size(h, w, default_template_radius(hb, wb, rc)))
    shared = torch.autograd.grad(
        exhaustive_scores(fm, fb, valid, k, rc, spectra=spectra, fft_backward=True), (fm, fb), cot
    )
    for r, a, s in zip(ref, got, shared, strict=True):
        assert float(r.abs().max()) > 1e-3  # a real gradient, not two zeros
        torch.testing.assert_close(a, r, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(s, r, rtol=1e-10, atol=1e-10)
    # only one input needing a gradient: the other is not computed, this one still right
    only_bev = torch.autograd.grad(fft(fm.detach(), fb), fb, cot)[0]
    torch.testing.assert_close(only_bev, ref[1], rtol=1e-10, atol=1e-10)


def test_the_tiny_models_volumes_and_gradients_equal_the_direct_reference(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The fast matching (one template sampling per sample, flipped sampling, the first
    quadrant's templates rotated, rfft2, the FFT backward) gives the tiny model in training
    the same volumes (to 1e-5) and the same gradients of its loss (to float32 rounding) as
    the direct correlation of tests/model/reference_matching.py put in its place."""
    from rho_track.model import RhoModel, make_config, rho

    torch.manual_seed(0)
    model = RhoModel(make_config("tiny")).train()
    b, size = 2, 24  # a 12 m map: the reference's direct correlation stays quick
    views, k_mat = _random_views(model, b)
    inputs = {"views": views, "K": k_mat, "map": torch.randint(0, 4, (b, 3, size, size))}
    gt = torch.cat([torch.rand(b, 2) * (size - 1), torch.rand(b, 1) * 360.0], dim=1)
    outs = {}
    for reference in (True, False):
        with monkeypatch.context() as m:
            if reference:
                m.setattr(rho, "make_templates", reference_matching.make_templates)
                m.setattr(rho, "correlate", reference_matching.correlate)
            model.zero_grad(set_to_none=True)
            out = model(inputs, num_rotations=16)
            model.loss(out, gt).backward()
        grads = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
        outs[reference] = (out["log_probs"].detach(), grads)
    torch.testing.assert_close(outs[False][0], outs[True][0], rtol=0, atol=1e-5)
    ref, got = outs[True][1], outs[False][1]
    assert float(ref.norm()) > 0.0
    assert float((got - ref).norm() / ref.norm()) < 1e-4
