"""Temperature calibration recovers a known temperature and the HDR coverage of a
calibrated volume matches its level, on volumes whose truth is drawn from a known law."""

from __future__ import annotations

import numpy as np
import torch

from rho_track.learn.calibrate import _nll, fit_temperature, hdr_coverage


def _volumes(n: int, overconfidence: float, seed: int = 0):
    """True law p = softmax(logits); the 'model' reports softmax(overconfidence * logits).
    Ground truth is sampled from the true law at cell centres."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    vols, gts = [], []
    k, h, w = 8, 12, 12
    for _ in range(n):
        logits = 2.0 * torch.randn(1, k, h, w, generator=g)
        p = torch.softmax(logits.flatten(), 0).numpy().astype(np.float64)
        cell = rng.choice(p.size, p=p / p.sum())
        kk, rem = divmod(int(cell), h * w)
        v, u = divmod(rem, w)
        vols.append(torch.log_softmax((overconfidence * logits).flatten(), 0).view(1, k, h, w))
        gts.append(torch.tensor([[float(u), float(v), kk * 360.0 / k]]))
    return vols, gts


def test_fit_recovers_the_temperature_and_calibrates_the_hdr() -> None:
    vols, gts = _volumes(600, overconfidence=3.0)
    t = fit_temperature(vols, gts)
    assert 2.5 < t < 3.6
    assert _nll(vols, gts, t) < _nll(vols, gts, 1.0)
    before = hdr_coverage(vols, gts, 1.0)
    after = hdr_coverage(vols, gts, t)
    assert before["HDR90"] < 80.0  # over-confident: the 90 % region misses the truth often
    assert abs(after["HDR50"] - 50.0) < 7.0
    assert abs(after["HDR90"] - 90.0) < 5.0


def test_a_calibrated_volume_keeps_temperature_one() -> None:
    vols, gts = _volumes(400, overconfidence=1.0, seed=1)
    assert 0.8 < fit_temperature(vols, gts) < 1.25
