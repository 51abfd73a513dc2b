"""rho-track checkpoints: the model's weights, config and calibration in one file that is
parsed, never executed.

Format ``rho-track-checkpoint/2`` is a safetensors file: the weights as tensors, and in its
JSON header (``__metadata__``, strings only) ``format``, ``config`` (ModelConfig as JSON),
``temperature`` (the calibrated volume temperature, 1.0 until ``rho-track calibrate``
sets it), optionally ``temperature_pinhole`` (that of pinhole frames, which a RHO model
matches with its pinhole branch alone: ``calibrate --camera pinhole``), ``info`` (how it
was trained and evaluated, JSON) and ``weights_sha256``: the SHA-256 of the weights (each
tensor's name, dtype, shape and bytes, in name order), checked on every load, so a
truncated or edited file is refused, never half-loaded.

Format ``rho-track-checkpoint/1`` (a ``torch.save`` pickle) is refused by the loader, which
names the converter: ``rho-track checkpoint convert OLD NEW`` reads it with PyTorch's
restricted unpickler (``weights_only=True``: tensors and plain containers only, no code)
and writes format 2 with the same weights.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from rho_track.errors import ConfigError, RhoTrackError
from rho_track.io_utils import atomic_write_bytes
from rho_track.model.configs import config_from_dict, config_to_dict
from rho_track.model.rho import RhoModel

FORMAT = "rho-track-checkpoint/2"
OLD_FORMAT = "rho-track-checkpoint/1"
# the bundled checkpoint per camera model: a log gets its camera's (localize, evaluate,
# calibrate, train --init shipped-pinhole): panoramas the panoramic model (tiny_v3 epoch
# 17), pinhole logs the model trained on pinhole views alone (tiny_v9 epoch 25, 32 m BEV;
# docs/MODEL_CARD.md)
SHIPPED = {"equirectangular": "rho_tiny.safetensors", "pinhole": "rho_tiny_pinhole.safetensors"}
# the info entry ``calibrate`` writes per camera (its ``--camera``)
CALIBRATION_KEYS = {"panorama": "calibration", "pinhole": "calibration_pinhole"}
_ZIP = b"PK\x03\x04"  # torch.save's zip container (format 1)
_PICKLE = b"\x80"  # a bare pickle's protocol opcode (torch.save with the legacy format)


class CheckpointError(RhoTrackError):
    """A model file rho-track will not load (foreign, old, truncated or edited)."""


def shipped_checkpoint(camera_model: str = "equirectangular") -> Path:
    """The checkpoint bundled with the package for ``camera_model`` (``equirectangular``
    or ``pinhole``; both trained on the Helsinki synthetic data, docs/MODEL_CARD.md)."""
    if camera_model not in SHIPPED:
        raise ConfigError(
            f"no shipped checkpoint for camera model {camera_model!r} (have: {', '.join(SHIPPED)})"
        )
    folder = resources.files("rho_track") / "data" / "checkpoints"
    return Path(str(folder / SHIPPED[camera_model]))


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 over each tensor's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu()
        h.update(json.dumps([name, str(t.dtype), list(t.shape)]).encode())
        h.update(t.reshape(-1).contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def encode_checkpoint(
    state_dict: dict[str, torch.Tensor],
    config: dict[str, Any],
    temperature: float = 1.0,
    info: dict[str, Any] | None = None,
    temperature_pinhole: float | None = None,
) -> bytes:
    """The bytes of a format-2 file."""
    tensors = {k: v.detach().cpu().clone() for k, v in state_dict.items()}  # no shared storage
    meta = {
        "format": FORMAT,
        "config": json.dumps(config, sort_keys=True),
        "temperature": repr(float(temperature)),
        "info": json.dumps(info or {}, sort_keys=True, default=str),
        "weights_sha256": weights_sha256(tensors),
    }
    if temperature_pinhole is not None:
        meta["temperature_pinhole"] = repr(float(temperature_pinhole))
    return bytes(st_save(tensors, metadata=meta))


def save_checkpoint(
    path: str | os.PathLike[str],
    model: RhoModel,
    temperature: float = 1.0,
    info: dict[str, Any] | None = None,
    temperature_pinhole: float | None = None,
) -> Path:
    data = encode_checkpoint(
        model.state_dict(), config_to_dict(model.cfg), temperature, info, temperature_pinhole
    )
    return atomic_write_bytes(path, data)


def read_checkpoint(path: str | os.PathLike[str]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The weights and the header (format, config, temperature, info, weights_sha256) of a
    format-2 file, its hash checked; CheckpointError for anything else."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{p}: cannot read it ({e.strerror or e})") from None
    # a safetensors header (8-byte length, then JSON) may begin with the pickle opcode's
    # byte: its length's low byte (1 in 256 files)
    safetensors = data[8:9] == b"{"
    if not safetensors and (data[:4] == _ZIP or data[:1] == _PICKLE):
        raise CheckpointError(
            f"{p}: an old pickle-based checkpoint (or not rho-track's); rho-track loads no "
            f"pickles: run `rho-track checkpoint convert {p} NEW.safetensors` once"
        )
    try:
        tensors = st_load(data)
        header_len = int.from_bytes(data[:8], "little")
        meta = json.loads(data[8 : 8 + header_len]).get("__metadata__") or {}
    except (SafetensorError, ValueError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{p}: not a readable checkpoint ({str(e)[:120]})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a {FORMAT} file (format {meta.get('format')!r})")
    try:
        header: dict[str, Any] = {
            "format": FORMAT,
            "config": json.loads(meta["config"]),
            "temperature": float(meta["temperature"]),
            "info": json.loads(meta["info"]),
            "weights_sha256": str(meta["weights_sha256"]),
            "temperature_pinhole": float(meta["temperature_pinhole"])
            if "temperature_pinhole" in meta
            else None,
        }
    except (KeyError, ValueError, TypeError):
        raise CheckpointError(f"{p}: a malformed checkpoint header") from None
    for key in ("temperature", "temperature_pinhole"):
        t = header[key]
        if t is not None and not (math.isfinite(t) and t > 0):
            raise CheckpointError(f"{p}: a {key} of {t}")
    if weights_sha256(tensors) != header["weights_sha256"]:
        raise CheckpointError(f"{p}: its weights do not match their SHA-256 (edited or damaged)")
    return tensors, header


def load_checkpoint(
    path: str | os.PathLike[str] | None = None, map_location: str = "cpu"
) -> tuple[RhoModel, dict[str, Any]]:
    """Model (in eval mode) and the checkpoint's header (config, temperature, info)."""
    p = Path(path) if path is not None else shipped_checkpoint()
    if not p.exists():
        raise RhoTrackError(f"{p}: no such checkpoint")
    tensors, header = read_checkpoint(p)
    try:
        model = RhoModel(config_from_dict(header["config"]))
        model.load_state_dict(tensors)
    except (ConfigError, TypeError, ValueError) as e:
        raise CheckpointError(f"{p}: {e}") from None
    except RuntimeError as e:  # missing, unexpected or mis-shaped weights
        first = str(e).splitlines()[0]
        raise CheckpointError(f"{p}: its weights do not fit its config ({first})") from None
    model.to(map_location).eval()
    return model, header


def convert_checkpoint(old: str | os.PathLike[str], new: str | os.PathLike[str]) -> Path:
    """A format-1 file (``torch.save`` dict) as a format-2 file with the same weights, read
    with ``torch.load(weights_only=True)``: tensors and plain containers only, so a file
    that holds anything else (code) is refused, never run."""
    p = Path(old)
    if not p.exists():
        raise RhoTrackError(f"{p}: no such checkpoint")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # the restricted unpickler refused it, or it is not a pickle
        first = (str(e).splitlines() or [type(e).__name__])[0][:160]
        raise CheckpointError(f"{p}: not a plain {OLD_FORMAT} file ({first})") from None
    if not isinstance(blob, dict) or blob.get("format") != OLD_FORMAT:
        raise CheckpointError(f"{p}: not a {OLD_FORMAT} file")
    try:
        cfg = config_from_dict(blob["config"])
        state = dict(blob["state_dict"])
        RhoModel(cfg).load_state_dict(state)
        data = encode_checkpoint(
            state, config_to_dict(cfg), float(blob.get("temperature", 1.0)), blob.get("info")
        )
    except (KeyError, TypeError, ValueError, RuntimeError, ConfigError) as e:
        raise CheckpointError(f"{p}: a malformed {OLD_FORMAT} file ({e})") from None
    return atomic_write_bytes(new, data)


_DESCRIBED = ("name", "architecture", "fusion", "encoder", "num_views", "pinhole_hfov_deg",
              "view_width", "view_height", "depth_max_m", "tile_half_size_m",
              "num_rotations_eval", "image_norm")  # fmt: skip


def uncalibrated(info: dict[str, Any]) -> list[str]:
    """The cameras of ``CALIBRATION_KEYS`` whose temperature a checkpoint's info records
    no calibration of."""
    return [camera for camera, key in CALIBRATION_KEYS.items() if not info.get(key)]


def describe(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What a checkpoint is (``rho-track checkpoint info``): format, architecture, size,
    training data, calibration and the verified weights hash."""
    p = Path(path)
    tensors, header = read_checkpoint(p)
    cfg, info = header["config"], header["info"]
    train = info.get("train_config") or {}
    calib = info.get("calibration") or {}
    return {
        "file": str(p),
        "bytes": p.stat().st_size,
        "format": header["format"],
        "weights_sha256": header["weights_sha256"],
        "weights_verified": True,  # read_checkpoint refuses a mismatch
        "architecture": {k: cfg.get(k) for k in _DESCRIBED},
        "parameters": int(sum(t.numel() for t in tensors.values())),
        "temperature": header["temperature"],
        "temperature_pinhole": header["temperature_pinhole"],
        "training": {
            "dataset": train.get("dataset"),
            "variations": train.get("variations"),
            "epoch": info.get("checkpoint_epoch"),
            "steps": info.get("total_steps", info.get("checkpoint_step")),
            "best_val_loss": info.get("best_val_loss"),
            "hardware": info.get("hardware"),
            "camera_heights_m": info.get("camera_heights_m"),
        },
        "calibration": {
            "frames": calib.get("frames"),
            "variations": calib.get("variations"),
            "nll_before": (calib.get("before") or {}).get("nll"),
            "nll_after": (calib.get("after") or {}).get("nll"),
        }
        if calib
        else None,
        "calibration_pinhole": info.get("calibration_pinhole"),
        "note": info.get("note"),
    }
