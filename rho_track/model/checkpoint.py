"""rho-track checkpoints: a small file with the model config, weights and calibration.

Format ``rho-track-checkpoint/1``: a ``torch.save`` dict with ``config`` (ModelConfig as a
dict), ``state_dict``, ``temperature`` (the calibrated temperature, 1.0 until
``rho-track calibrate`` sets it) and ``info`` (how it was trained and evaluated).
"""

from __future__ import annotations

import io
import os
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from rho_track.errors import ConfigError, RhoTrackError
from rho_track.io_utils import atomic_write_bytes
from rho_track.model.configs import config_from_dict, config_to_dict
from rho_track.model.rho import RhoModel

FORMAT = "rho-track-checkpoint/1"
SHIPPED = "rho_tiny.pt"


def shipped_checkpoint() -> Path:
    """The checkpoint bundled with the package (trained on the Helsinki synthetic data)."""
    return Path(str(resources.files("rho_track") / "data" / "checkpoints" / SHIPPED))


def save_checkpoint(
    path: str | os.PathLike[str],
    model: RhoModel,
    temperature: float = 1.0,
    info: dict[str, Any] | None = None,
) -> Path:
    blob = {
        "format": FORMAT,
        "config": config_to_dict(model.cfg),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "temperature": float(temperature),
        "info": info or {},
    }
    buf = io.BytesIO()
    torch.save(blob, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(
    path: str | os.PathLike[str] | None = None, map_location: str = "cpu"
) -> tuple[RhoModel, dict[str, Any]]:
    """Model (in eval mode) and the checkpoint dict (config, temperature, info)."""
    p = Path(path) if path is not None else shipped_checkpoint()
    if not p.exists():
        raise RhoTrackError(f"{p}: no such checkpoint")
    try:
        blob = torch.load(p, map_location=map_location, weights_only=False)
    except Exception as e:  # a truncated or foreign file
        raise RhoTrackError(f"{p}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ConfigError(f"{p}: not a {FORMAT} file")
    model = RhoModel(config_from_dict(blob["config"]))
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, blob
