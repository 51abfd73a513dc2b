"""Position-Orientation Fusion (POF) of the panorama and pinhole score volumes, and the
paper's fusion ablations. Volumes are ``[B,K,H,W]`` (rotation, row, column).

POF, exactly the paper's two stages (alpha, beta in [0, 1]):
    log P_pano   = LogSoftmax(S_pano)                      over the whole volume
    log P_uv     = LSE_theta(log P_pano)                   position prior [B,1,H,W]
    log P_1      = LogSoftmax(S_1)
    log S_1'     = (1 - alpha) log P_1 + alpha log P_uv
    log P_1'     = LogSoftmax(log S_1')
    log P_theta  = LSE_x(log P_1')                         orientation prior [B,K,1,1]
    log S_fused  = (1 - beta) log P_pano + beta log P_theta
Ablations: ``none`` -> log P_pano; ``prior_uv`` -> log S_1' (pinhole base, position prior
only); ``prior_theta`` -> (1 - beta) log P_pano + beta LSE_x(log P_1) (orientation prior
only). Every output is renormalized with a final LogSoftmax so it is a log-probability
volume (this does not move its argmax).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def log_softmax_volume(s: Tensor) -> Tensor:
    """LogSoftmax over (K, H, W) per sample."""
    b = s.shape[0]
    return torch.log_softmax(s.reshape(b, -1), dim=1).reshape(s.shape)


def position_prior(log_p: Tensor) -> Tensor:
    return torch.logsumexp(log_p, dim=1, keepdim=True)  # B,1,H,W


def orientation_prior(log_p: Tensor) -> Tensor:
    return torch.logsumexp(log_p, dim=(2, 3), keepdim=True)  # B,K,1,1


def pof(s_pano: Tensor, s_pin: Tensor, alpha: Tensor, beta: Tensor) -> Tensor:
    lp_pano = log_softmax_volume(s_pano)
    lp_1 = log_softmax_volume(s_pin)
    s1p = (1 - alpha) * lp_1 + alpha * position_prior(lp_pano)
    lp_1p = log_softmax_volume(s1p)
    fused = (1 - beta) * lp_pano + beta * orientation_prior(lp_1p)
    return log_softmax_volume(fused)


def fuse(kind: str, s_pano: Tensor, s_pin: Tensor, alpha: Tensor, beta: Tensor) -> Tensor:
    if kind == "pof":
        return pof(s_pano, s_pin, alpha, beta)
    lp_pano = log_softmax_volume(s_pano)
    if kind == "none":
        return lp_pano
    lp_1 = log_softmax_volume(s_pin)
    if kind == "prior_uv":
        return log_softmax_volume((1 - alpha) * lp_1 + alpha * position_prior(lp_pano))
    if kind == "prior_theta":
        return log_softmax_volume((1 - beta) * lp_pano + beta * orientation_prior(lp_1))
    raise ValueError(f"unknown fusion {kind!r}")


class Fusion(nn.Module):
    """Learnable alpha and beta, kept in [0, 1] by a sigmoid, initialized at 0.5."""

    def __init__(self, kind: str) -> None:
        super().__init__()
        self.kind = kind
        self.alpha_logit = nn.Parameter(torch.zeros(()))
        self.beta_logit = nn.Parameter(torch.zeros(()))

    @property
    def alpha(self) -> Tensor:
        return torch.sigmoid(self.alpha_logit)

    @property
    def beta(self) -> Tensor:
        return torch.sigmoid(self.beta_logit)

    def forward(self, s_pano: Tensor, s_pin: Tensor) -> Tensor:
        return fuse(self.kind, s_pano, s_pin, self.alpha, self.beta)
