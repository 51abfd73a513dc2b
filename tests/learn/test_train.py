"""Training pieces: a CI-sized DDP run (two CPU processes, gloo) whose ranks end with
identical parameters, and the checkpoint round trip."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import lightning as L
import pytest
import torch
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.strategies import DDPStrategy
from torch.utils.data import DataLoader, Dataset

from rho_track.learn.train import RhoLightning
from rho_track.model import RhoModel, make_config
from rho_track.model.checkpoint import load_checkpoint, save_checkpoint
from rho_track.model.configs import config_to_dict

SMALL = {
    "view_width": 48,
    "view_height": 32,
    "tile_half_size_m": 8.0,
    "depth_max_m": 6.0,
    "num_rotations_train": 8,
    "num_rotations_eval": 8,
}


class _Random(Dataset[dict[str, Any]]):
    def __init__(self, cfg, n: int = 8) -> None:
        self.cfg, self.n = cfg, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, Any]:
        g = torch.Generator().manual_seed(i)
        f = 0.5 * 48 / math.tan(math.radians(self.cfg.view_hfov_deg) / 2)
        s = self.cfg.tile_size_px
        return {
            "views": torch.randint(0, 255, (3, 3, 32, 48), generator=g, dtype=torch.uint8),
            "K": torch.tensor([[f, 0, 23.5], [0, f, 15.5], [0, 0, 1.0]]).expand(3, 3, 3),
            "map": torch.randint(0, 4, (3, s, s), generator=g),
            "gt": torch.tensor([s / 2, s / 2, 30.0 * i]),
        }


class _CheckSync(Callback):
    def __init__(self, out: str) -> None:
        self.out = out

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        vec = torch.cat([p.detach().flatten() for p in pl_module.parameters()])
        gathered = trainer.strategy.all_gather(vec)  # [world, P]
        if trainer.global_rank == 0:
            moved = float((vec - self.initial).abs().max())
            spread = float((gathered - gathered[0]).abs().max())
            Path(self.out).write_text(f"{trainer.world_size} {spread} {moved}")

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.initial = torch.cat([p.detach().flatten().clone() for p in pl_module.parameters()])


def test_ddp_two_cpu_processes_agree_on_parameters(tmp_path) -> None:
    cfg = make_config("tiny", SMALL)
    module = RhoLightning(config_to_dict(cfg), lr=1e-3)
    out = tmp_path / "sync.txt"
    trainer = L.Trainer(
        accelerator="cpu",
        devices=2,
        strategy=DDPStrategy(process_group_backend="gloo", start_method="spawn"),
        max_steps=3,
        callbacks=[_CheckSync(str(out))],
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp_path),
    )
    # each rank sees different samples (DistributedSampler); gradients are averaged
    trainer.fit(module, DataLoader(_Random(cfg), batch_size=1))
    world, spread, moved = out.read_text().split()
    assert int(world) == 2
    assert float(moved) > 0.0  # the parameters did change
    assert float(spread) == 0.0  # and are identical on both ranks


def test_checkpoint_round_trip(tmp_path) -> None:
    torch.manual_seed(0)
    model = RhoModel(make_config("tiny", SMALL)).eval()
    path = save_checkpoint(tmp_path / "m.safetensors", model, temperature=2.5, info={"note": "x"})
    loaded, blob = load_checkpoint(path)
    assert blob["temperature"] == 2.5 and blob["info"]["note"] == "x"
    data = _Random(model.cfg)[0]
    batch = {k: v[None] for k, v in data.items() if k != "gt"}
    with torch.no_grad():
        torch.testing.assert_close(model(batch)["log_probs"], loaded(batch)["log_probs"])


def test_bad_checkpoint_is_a_user_error(tmp_path) -> None:
    from rho_track.errors import RhoTrackError

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(RhoTrackError, match=r"bad\.pt"):
        load_checkpoint(bad)


def test_training_overfits_a_fixed_batch_to_near_zero_nll() -> None:
    """Four frames (distinct maps and headings) memorized in 200 Adam steps (10 of warm-up):
    the NLL of the true pose falls from chance (log of the volume size) to below one nat.
    (At lr 1e-2 the last loss is 0.33-0.46 over seeds 0-4 with 1 or 2 threads; 100 steps at
    3e-2 ended at 0.43-1.33 depending on the seed and the CPU: too close to the bound.)"""
    torch.manual_seed(0)
    cfg = make_config("tiny", SMALL)
    model = RhoModel(cfg)
    data = _Random(cfg, 4)
    batch = torch.utils.data.default_collate([data[i] for i in range(4)])
    inputs = {k: batch[k] for k in ("views", "K", "map")}
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    warmup = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: min(1.0, 0.1 * (i + 1)))
    losses = []
    for _ in range(200):
        loss = model.loss(model(inputs), batch["gt"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        warmup.step()
        losses.append(loss.item())
    chance = math.log(cfg.num_rotations_train * cfg.tile_size_px**2)
    assert losses[0] == pytest.approx(chance, abs=1.0)  # starts near uniform
    assert losses[1] < losses[0]  # one step already decreases it
    assert losses[-1] < 1.0  # near zero: most of the mass on the true cell


def test_warm_start_takes_the_checkpoint_weights_and_config(tmp_path) -> None:
    """``--init-from``: the run's model is the checkpoint's (its config over the preset's),
    so a continued run starts where the shipped model stopped."""
    from rho_track.learn.train import _warm_start

    torch.manual_seed(1)
    model = RhoModel(make_config("tiny", SMALL)).eval()
    path = save_checkpoint(tmp_path / "m.safetensors", model)
    warm = _warm_start(str(path))
    assert config_to_dict(warm.cfg) == config_to_dict(model.cfg)
    module = RhoLightning(config_to_dict(warm.cfg))  # what ``train`` builds, then loads
    fresh, want = module.model.state_dict(), model.state_dict()
    assert any(not torch.equal(fresh[k], v) for k, v in want.items())  # a fresh module differs
    module.model.load_state_dict(warm.state_dict())
    for k, v in want.items():  # ... until the checkpoint's weights are loaded
        torch.testing.assert_close(module.model.state_dict()[k], v)


def test_checkpoint_state_survives_a_moved_run_folder(tmp_path) -> None:
    """A run folder committed to the repository resumes on another machine: the best
    score and paths of the old absolute folder come back, moved into the new one, under
    the plain ModelCheckpoint's state key (so runs saved before keep resuming)."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    from rho_track.learn.train import _PortableCheckpoint

    kw = {"monitor": "val/loss", "save_last": True, "filename": "best"}
    old = ModelCheckpoint(dirpath="/elsewhere/run/checkpoints", **kw)
    old.best_model_score = torch.tensor(7.81)
    old.best_model_path = "/elsewhere/run/checkpoints/best.ckpt"
    old.best_k_models = {old.best_model_path: torch.tensor(7.81)}
    new = _PortableCheckpoint(dirpath=str(tmp_path / "checkpoints"), **kw)
    assert new.state_key == old.state_key
    new.load_state_dict(old.state_dict())
    assert float(new.best_model_score) == pytest.approx(7.81)
    assert new.best_model_path == str(tmp_path / "checkpoints" / "best.ckpt")
    assert list(new.best_k_models) == [new.best_model_path]


def test_frame_normalization_undoes_exposure_and_gain() -> None:
    """``image_norm=frame``: a frame seen darker and with lower contrast (gain and offset
    per frame, no clipping) reaches the encoder unchanged; ``imagenet`` (the shipped
    models' default) is the fixed per-channel formula; each frame of a batch is
    normalized by itself only."""
    from rho_track.model.image_encoder import normalize_image

    g = torch.Generator().manual_seed(3)
    bright = torch.randint(60, 200, (2, 3, 3, 8, 12), generator=g, dtype=torch.uint8)
    # night-like: quarter gain, small offset; exact in uint8 because bright is a multiple
    bright = (bright // 4) * 4
    dark = (bright // 4 + 3).to(torch.uint8)
    a, b = normalize_image(bright, "frame"), normalize_image(dark, "frame")
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    assert abs(float(a[0].mean())) < 1e-5
    assert float(a[0].std()) == pytest.approx(1.0, abs=0.01)
    mixed = torch.stack([bright[0], dark[1]])  # a batch mixing both: per-frame statistics
    torch.testing.assert_close(normalize_image(mixed, "frame")[1], b[1], atol=1e-5, rtol=1e-5)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    torch.testing.assert_close(normalize_image(bright), (bright / 255.0 - mean) / std)
    assert not torch.allclose(normalize_image(bright), normalize_image(dark), atol=0.1)
    flat = torch.zeros(1, 3, 3, 8, 12, dtype=torch.uint8)  # a black frame stays finite
    assert torch.isfinite(normalize_image(flat, "frame")).all()


def test_warm_start_takes_shape_keeping_overrides_and_refuses_others(tmp_path) -> None:
    """``--init-from M --set image_norm=frame``: the run's config is M's with the override
    on top; an override that changes the weights' shapes is a ConfigError before training."""
    from rho_track.errors import ConfigError
    from rho_track.learn.train import TrainConfig, _warm_start, train

    torch.manual_seed(1)
    model = RhoModel(make_config("tiny", SMALL)).eval()
    path = save_checkpoint(tmp_path / "m.safetensors", model)
    warm = _warm_start(str(path))
    cfg = make_config("tiny", ["image_norm=frame"], base=warm.cfg)
    assert cfg.image_norm == "frame" and cfg.view_width == 48 and warm.cfg.image_norm == "imagenet"
    module = RhoModel(cfg)
    module.load_state_dict(warm.state_dict())  # same shapes: loads
    with pytest.raises(ConfigError, match=r"image_norm.*gamma"):
        make_config("tiny", ["image_norm=gamma"])
    bad = TrainConfig(
        dataset=str(tmp_path / "none"), out=str(tmp_path / "run"), init_from=str(path),
        overrides=("latent_dim=16",),
    )  # fmt: skip
    with pytest.raises(ConfigError, match="changes the shapes"):
        train(bad)


class _Worsening(L.LightningModule):
    """A tiny module whose validation loss grows every epoch (the best stays epoch 0)."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
        return (self.w - 1.0).pow(2).sum()

    def validation_step(self, batch: Any, batch_idx: int) -> None:
        self.log("val/loss", float(self.current_epoch))

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_last_checkpoint_is_written_after_every_epoch_not_only_the_best(tmp_path) -> None:
    """Lightning 2.6 writes last.ckpt only when the monitored metric improves: an
    interruption then loses every epoch since the best. Ours writes it every epoch."""
    from rho_track.learn.train import _PortableCheckpoint

    data = DataLoader(torch.zeros(4, 1), batch_size=2)
    for on_epoch_end in (None, False):  # both of Lightning's saving paths
        shutil.rmtree(tmp_path, ignore_errors=True)
        ckpt = _PortableCheckpoint(dirpath=str(tmp_path), monitor="val/loss", save_last=True,
                                   filename="best",
                                   save_on_train_epoch_end=on_epoch_end)  # fmt: skip
        trainer = L.Trainer(max_epochs=3, callbacks=[ckpt], logger=False,
                            enable_progress_bar=False, enable_model_summary=False,
                            accelerator="cpu", num_sanity_val_steps=0)  # fmt: skip
        trainer.fit(_Worsening(), data, data)
        last = torch.load(tmp_path / "last.ckpt", weights_only=False, map_location="cpu")
        best = torch.load(tmp_path / "best.ckpt", weights_only=False, map_location="cpu")
        assert best["epoch"] == 0 and last["epoch"] == 2, on_epoch_end
        assert last["global_step"] == 6  # all three epochs' steps, ready to resume after them


def test_export_of_a_run_folder_names_its_dataset_and_keeps_its_weights(tmp_path) -> None:
    """``train --export-only``: the best checkpoint's weights, epoch and step go into
    model.safetensors, and the info names the dataset it was given (``checkpoint info``'s
    "trained on"), as the export at the end of a training run does."""
    from rho_track.learn.train import export_run
    from rho_track.model.checkpoint import describe

    torch.manual_seed(3)
    module = RhoLightning(config_to_dict(make_config("tiny", SMALL)), 1e-4, [1.2, 2.6])
    (tmp_path / "checkpoints").mkdir()
    blob = {"hyper_parameters": dict(module.hparams), "state_dict": module.state_dict(),
            "epoch": 4, "global_step": 40, "callbacks": {}}  # fmt: skip
    torch.save(blob, tmp_path / "checkpoints" / "best.ckpt")
    path = export_run(tmp_path, dataset="/data/helsinki_synth_v4")
    d = describe(path)
    assert d["training"]["dataset"] == "/data/helsinki_synth_v4"
    assert (d["training"]["epoch"], d["training"]["steps"]) == (4, 40)
    assert d["training"]["camera_heights_m"] == [1.2, 2.6]
    model, _ = load_checkpoint(path)
    for k, v in module.model.state_dict().items():
        torch.testing.assert_close(model.state_dict()[k], v)


def test_cosine_schedule_anneals_from_lr_to_a_hundredth_over_its_epochs() -> None:
    """``--lr-schedule cosine``: lr_k = lr/100 + (lr - lr/100) (1 + cos(pi k / n)) / 2,
    stepped once per epoch, so a warm restart of a converged run ends at lr / 100."""
    module = RhoLightning(
        config_to_dict(make_config("tiny", SMALL)), lr=1e-3, lr_schedule="cosine",
        schedule_epochs=4,
    )  # fmt: skip
    conf = module.configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    assert conf["lr_scheduler"]["interval"] == "epoch"
    seen = []
    for _ in range(4):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    seen.append(opt.param_groups[0]["lr"])
    lo = 1e-5
    want = [lo + (1e-3 - lo) * (1 + math.cos(math.pi * k / 4)) / 2 for k in range(5)]
    assert seen == pytest.approx(want, rel=1e-9)
    assert seen[2] == pytest.approx(5.05e-4) and seen[4] == pytest.approx(1e-5)


def test_cosine_schedule_needs_its_length_and_a_resume_keeps_the_schedule(tmp_path) -> None:
    from rho_track.errors import ConfigError
    from rho_track.learn.train import TrainConfig, _resumed_config

    with pytest.raises(ConfigError, match="needs max_epochs"):
        TrainConfig(dataset="d", lr_schedule="cosine", max_epochs=-1)
    with pytest.raises(ConfigError, match="lr_schedule"):
        TrainConfig(dataset="d", lr_schedule="step")
    cfg = make_config("tiny", SMALL)
    last = tmp_path / "last.ckpt"
    hp = {"model_config": config_to_dict(cfg), "lr": 1e-4, "lr_schedule": "cosine",
          "schedule_epochs": 12}  # fmt: skip
    torch.save({"hyper_parameters": hp}, last)
    same = TrainConfig(dataset="d", lr_schedule="cosine", max_epochs=12, lr=1e-4)
    assert _resumed_config(last, same) == cfg
    others = (
        TrainConfig(dataset="d", lr=1e-4),  # plateau
        TrainConfig(dataset="d", lr_schedule="cosine", max_epochs=20, lr=1e-4),
        TrainConfig(dataset="d", lr_schedule="cosine", max_epochs=12, lr=5e-5),
    )
    for other in others:
        with pytest.raises(ConfigError, match=r"cosine over 12 epochs from lr 0\.0001"):
            _resumed_config(last, other)
    # a run saved before the option: plateau
    torch.save({"hyper_parameters": {"model_config": config_to_dict(cfg), "lr": 1e-3}}, last)
    assert _resumed_config(last, TrainConfig(dataset="d")) == cfg


class _LrSeen(Callback):
    def __init__(self) -> None:
        self.lrs: list[float] = []

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.lrs.append(trainer.optimizers[0].param_groups[0]["lr"])


def test_cosine_run_steps_per_epoch_and_resumes_where_it_stopped(tmp_path) -> None:
    """Under Lightning: a cosine run of 4 epochs stopped after 2 and resumed from
    last.ckpt trains its epochs at the formula's rates, as one uninterrupted run would."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    cfg = make_config("tiny", SMALL)
    data = DataLoader(_Random(cfg, 2), batch_size=2)
    lo = 1e-5
    want = [lo + (1e-3 - lo) * (1 + math.cos(math.pi * k / 4)) / 2 for k in range(4)]
    seen = []
    for epochs, resume in ((2, None), (4, tmp_path / "last.ckpt")):
        torch.manual_seed(0)
        module = RhoLightning(config_to_dict(cfg), lr=1e-3, lr_schedule="cosine",
                              schedule_epochs=4)  # fmt: skip
        lrs = _LrSeen()
        trainer = L.Trainer(
            max_epochs=epochs, accelerator="cpu", logger=False, enable_progress_bar=False,
            enable_model_summary=False, num_sanity_val_steps=0,
            callbacks=[ModelCheckpoint(dirpath=str(tmp_path), save_last=True), lrs],
        )  # fmt: skip
        trainer.fit(module, data, data, ckpt_path=str(resume) if resume else None)
        seen += lrs.lrs
    assert seen == pytest.approx(want, rel=1e-9)
