"""Checkpoints are parsed, never executed: the shipped file and a converted old-format file
give identical volumes; a planted pickle, a flipped byte or a truncated file is refused."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import pytest
import torch

from rho_track.cli import main
from rho_track.model import RhoModel
from rho_track.model.checkpoint import (
    OLD_FORMAT,
    CheckpointError,
    convert_checkpoint,
    describe,
    load_checkpoint,
    read_checkpoint,
    shipped_checkpoint,
)


def _batch(model: RhoModel) -> dict[str, torch.Tensor]:
    """Random views and a random map tile of the model's sizes (seeded)."""
    cfg = model.cfg
    g = torch.Generator().manual_seed(3)
    w, h = cfg.view_width, cfg.view_height
    f = 0.5 * w / math.tan(math.radians(cfg.view_hfov_deg) / 2)
    K = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    s = cfg.tile_size_px
    return {
        "views": torch.randint(0, 255, (1, model.num_views, 3, h, w), generator=g).byte(),
        "K": K.expand(1, model.num_views, 3, 3),
        "map": torch.randint(0, 4, (1, 3, s, s), generator=g),
    }


def _volume(model: RhoModel) -> torch.Tensor:
    with torch.no_grad():
        return model(_batch(model))["log_probs"]


def _old_format(path: Path, extra: object = None) -> Path:
    """The shipped model in format 1 (``torch.save`` dict), as checkpoints were written."""
    model, header = load_checkpoint()
    info = dict(header["info"])
    if extra is not None:
        info["extra"] = extra
    blob = {"format": OLD_FORMAT, "config": header["config"], "state_dict": model.state_dict(),
            "temperature": header["temperature"], "info": info}  # fmt: skip
    torch.save(blob, path)
    return path


class _Payload:
    """Runs a shell command when unpickled (the attack on ``torch.load(weights_only=False)``)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def test_shipped_checkpoint_verifies_and_describes_itself() -> None:
    d = describe(shipped_checkpoint())
    assert d["format"] == "rho-track-checkpoint/2" and d["weights_verified"]
    assert len(d["weights_sha256"]) == 64 and d["parameters"] > 100_000
    assert d["architecture"]["name"] == "tiny" and 0.5 < d["temperature"] < 2.0
    model, header = load_checkpoint()
    assert header["weights_sha256"] == d["weights_sha256"]
    assert sum(p.numel() for p in model.state_dict().values()) == d["parameters"]


def test_old_format_converts_to_identical_volumes(tmp_path: Path) -> None:
    old = _old_format(tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="checkpoint convert"):  # named, never unpickled
        load_checkpoint(old)
    new = convert_checkpoint(old, tmp_path / "new.safetensors")
    a, ha = load_checkpoint()
    b, hb = load_checkpoint(new)
    assert ha["weights_sha256"] == hb["weights_sha256"]
    assert ha["temperature"] == hb["temperature"] and ha["config"] == hb["config"]
    assert hb["info"]["calibration"] == ha["info"]["calibration"]
    assert torch.equal(_volume(a), _volume(b))


def test_a_malicious_checkpoint_is_refused_and_never_runs(tmp_path, capsys) -> None:
    marker = tmp_path / "pwned"
    evil = _old_format(tmp_path / "evil.pt", extra=_Payload(marker))
    for argv in (
        ["localize", str(tmp_path / "x.mcap"), "--osm", "helsinki", "--out",
         str(tmp_path / "res.mcap"), "--checkpoint", str(evil)],
        ["checkpoint", "convert", str(evil), str(tmp_path / "conv.safetensors")],
        ["checkpoint", "info", str(evil)],
    ):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "evil.pt" in err, err
    assert not marker.exists()
    assert not (tmp_path / "conv.safetensors").exists() and not (tmp_path / "res.mcap").exists()


def _corrupt(path: Path, where: str) -> None:
    data = bytearray(path.read_bytes())
    header = int.from_bytes(data[:8], "little")
    if where == "weights":
        data[8 + header + 1000] ^= 0x01  # one bit of one weight
    elif where == "truncated":
        del data[len(data) // 2 :]
    elif where == "header":
        meta = json.loads(data[8 : 8 + header])
        meta["__metadata__"]["temperature"] = "-1"
        raw = json.dumps(meta).encode()
        data = bytearray(len(raw).to_bytes(8, "little") + raw + data[8 + header :])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("where", ["weights", "truncated", "header"])
def test_an_edited_or_damaged_file_is_refused(tmp_path: Path, where: str) -> None:
    p = tmp_path / "m.safetensors"
    p.write_bytes(shipped_checkpoint().read_bytes())
    _corrupt(p, where)
    with pytest.raises(CheckpointError, match=r"m\.safetensors"):
        read_checkpoint(p)
    assert main(["checkpoint", "info", str(p)]) == 2


def test_checkpoint_info_prints_the_hash_and_json(capsys) -> None:
    assert main(["checkpoint", "info", str(shipped_checkpoint())]) == 0
    text = capsys.readouterr().out
    assert describe(shipped_checkpoint())["weights_sha256"] in text and "verified" in text
    assert main(["checkpoint", "info", "--json", str(shipped_checkpoint())]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["training"]["epoch"] == 17 and d["calibration"]["frames"] == 96


def test_a_header_length_that_starts_with_the_pickle_byte_loads(tmp_path: Path) -> None:
    """A file whose header length's low byte is 0x80 (the pickle protocol opcode) is a
    safetensors file like any other, not an old pickle (1 in 256 exported files was
    refused as one)."""
    from rho_track.model.checkpoint import encode_checkpoint

    model, header = load_checkpoint()
    for pad in range(256):
        data = encode_checkpoint(model.state_dict(), header["config"], 0.9, {"pad": "x" * pad})
        if data[0] == 0x80:
            break
    p = tmp_path / "m.safetensors"
    p.write_bytes(data)
    tensors, h = read_checkpoint(p)
    assert data[0] == 0x80 and set(tensors) == set(model.state_dict())
    assert h["weights_sha256"] == header["weights_sha256"] and h["info"]["pad"] == "x" * pad
    assert main(["checkpoint", "info", str(p)]) == 0


def test_a_foreign_file_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "notes.safetensors"
    p.write_bytes(io.BytesIO(b"\x10\x00\x00\x00\x00\x00\x00\x00{}").getvalue())
    with pytest.raises(CheckpointError):
        load_checkpoint(p)


def test_the_pinhole_temperature_round_trips_and_is_optional(tmp_path: Path) -> None:
    from rho_track.model.checkpoint import save_checkpoint

    model, header = load_checkpoint()
    a = save_checkpoint(tmp_path / "a.safetensors", model, 0.9, {"x": 1}, temperature_pinhole=2.5)
    b = save_checkpoint(tmp_path / "b.safetensors", model, 0.9, {"x": 1})
    ha, hb = read_checkpoint(a)[1], read_checkpoint(b)[1]
    assert ha["temperature_pinhole"] == 2.5 and hb["temperature_pinhole"] is None
    assert ha["temperature"] == hb["temperature"] == 0.9
    assert ha["weights_sha256"] == hb["weights_sha256"] == header["weights_sha256"]
