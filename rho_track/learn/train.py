"""Training (``rho-track train``) with PyTorch Lightning.

Loss: NLL of the ground-truth pose in the fused volume (trilinear, circular in yaw).
Adam + ReduceLROnPlateau on the validation loss with early stopping on it (or,
``lr_schedule="cosine"``, a cosine from ``lr`` toward ``lr / 100`` over ``max_epochs``,
epoch ``k`` at ``lr/100 + (lr - lr/100) (1 + cos(pi k / max_epochs)) / 2``, without early
stopping: the warm restart of a run whose plateau schedule has halved its rate away on
the validation's noise), best and last checkpoints, resume (on the run's own schedule), a
progress bar and a CSV log of losses and recalls. Device-agnostic:
``accelerator="auto"`` picks CUDA when available; several GPUs or nodes go through
Lightning's DDP strategy (``--devices N --strategy ddp``, or torchrun).

The GPS prior is simulated as OrienterNet does: the tile is centred on the truth plus a
uniform per-axis offset of at most ``max_offset_m``.

``pinhole_fraction`` > 0 mixes pinhole samples in (``learn.data``: one view of a random
FoV, yaw and tilt cut from the panorama), batch by batch (``MixedBatches``: a batch is all
panoramas or all pinhole views, so their tensors stack), in training and validation alike;
the validation logs the loss of each kind (``val/loss_pano``, ``val/loss_pinhole``) beside
the mixed ``val/loss`` that selects the best checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import asdict, dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback, EarlyStopping, ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger
from torch.utils.data import DataLoader

from rho_track._logger import logger
from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.geo import yaw_error
from rho_track.io_utils import atomic_write_text, writable_folder
from rho_track.learn.data import SampleConfig, TrainingSamples
from rho_track.learn.samplers import EpochShuffle, MixedBatches
from rho_track.metrics import recall
from rho_track.model.checkpoint import load_checkpoint, save_checkpoint, shipped_checkpoint
from rho_track.model.configs import (
    PRESETS,
    ModelConfig,
    config_from_dict,
    config_to_dict,
    make_config,
)
from rho_track.model.rho import RhoModel, readout
from sequences import variations

LR_SCHEDULES = ("plateau", "cosine")


@dataclass(frozen=True)
class TrainConfig:
    dataset: str
    out: str = "runs/tiny"
    preset: str = "tiny"
    overrides: tuple[str, ...] = ()  # model config key=value
    variations: str = "all"  # clean | all (the dataset's) | a comma-separated list
    batch_size: int = 4
    lr: float = 1e-3
    # plateau: halve the rate after an epoch without a lower val/loss (early stopping after
    # ``patience``); cosine: anneal it from lr toward lr / 100 over max_epochs, no early
    # stopping (a warm restart of a converged run)
    lr_schedule: str = "plateau"
    max_epochs: int = 30
    max_time_min: float | None = None
    max_steps: int = -1
    patience: int = 4  # early stopping on val/loss (epochs)
    val_frames: int | None = 160  # validation frames per epoch (None: all)
    max_offset_m: float = 16.0
    seed: int = 0
    val_seed: int | None = None  # None: seed + 1 (a continued run keeps its parent's frames)
    num_workers: int = 0
    accelerator: str = "auto"
    devices: str = "auto"
    strategy: str = "auto"
    resume: bool = False
    init_from: str | None = None  # warm start: a rho-track checkpoint's weights (and config)
    threads: int | None = None  # torch intra-op threads (None: torch's default)
    limit_train_batches: int | None = None  # smoke tests: batches per epoch
    pinhole_fraction: float = 0.0  # share of batches of pinhole samples (learn.data)
    pinhole_hfov_deg: tuple[float, float] = (60.0, 120.0)  # their FoV range

    @property
    def schedule_epochs(self) -> int | None:
        """The epochs a cosine schedule anneals over (None: the plateau schedule)."""
        return self.max_epochs if self.lr_schedule == "cosine" else None

    def __post_init__(self) -> None:
        if not 0.0 <= self.pinhole_fraction <= 1.0:
            raise ConfigError(f"pinhole_fraction must be in [0, 1], got {self.pinhole_fraction}")
        check(
            self,
            positive=("lr", "max_time_min"),
            non_negative=("patience", "max_offset_m", "seed", "val_seed", "num_workers"),
            at_least={"batch_size": 1, "val_frames": 1, "threads": 1, "limit_train_batches": 1},
            one_of={"preset": PRESETS, "lr_schedule": LR_SCHEDULES},
        )
        if self.lr_schedule == "cosine" and self.max_epochs == -1:
            raise ConfigError("TrainConfig.lr_schedule 'cosine' needs max_epochs (its length)")
        for name in ("max_epochs", "max_steps"):  # Lightning's -1: no limit
            v = getattr(self, name)
            if v != -1 and not v >= 1:
                raise ConfigError(f"TrainConfig.{name} must be -1 (no limit) or >= 1, got {v!r}")
        hfov = self.pinhole_hfov_deg
        if len(hfov) != 2 or not 0.0 < hfov[0] <= hfov[1] < 180.0:
            raise ConfigError(
                f"TrainConfig.pinhole_hfov_deg must be 0 < lo <= hi < 180, got {hfov!r}"
            )
        if self.devices != "auto" and _device_count(self.devices) is None:
            raise ConfigError(
                "TrainConfig.devices must be 'auto', -1 (all) or a number >= 1, got "
                f"{self.devices!r}"
            )
        if self.variations != "all":
            try:
                variations.parse_names(self.variations)
            except ConfigError as e:
                raise ConfigError(f"TrainConfig.variations: {e}") from None


def _device_count(text: str) -> int | None:
    """``devices`` as Lightning takes it (``train`` passes ``int(devices)``), None if not."""
    try:
        n = int(text)
    except ValueError:
        return None
    return n if n == -1 or n >= 1 else None


def model_inputs(batch: dict[str, Any]) -> dict[str, torch.Tensor]:
    return {k: batch[k] for k in ("views", "K", "map")}


def errors_m_deg(
    log_probs: torch.Tensor, gt: torch.Tensor, res: float
) -> tuple[np.ndarray, np.ndarray]:
    est = readout(log_probs.detach()).cpu().numpy()
    g = gt.detach().cpu().numpy()
    pos = np.hypot(est[:, 0] - g[:, 0], est[:, 1] - g[:, 1]) * res
    return pos, yaw_error(est[:, 2], g[:, 2])


class RhoLightning(L.LightningModule):
    def __init__(
        self,
        model_config: dict[str, Any],
        lr: float = 1e-3,
        camera_heights_m: list[float] | None = None,  # of the training data, for the export
        lr_schedule: str = "plateau",
        schedule_epochs: int | None = None,  # cosine: the epochs it anneals over
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.model = RhoModel(config_from_dict(model_config))
        self.lr = lr
        self.lr_schedule = lr_schedule
        self.schedule_epochs = schedule_epochs
        self._val: list[tuple[np.ndarray, np.ndarray]] = []

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        out = self.model(model_inputs(batch))
        loss = self.model.loss(out, batch["gt"])
        self.log("train/loss", loss, prog_bar=True, batch_size=batch["gt"].shape[0])
        if "alpha" in out:
            self.log("train/alpha", out["alpha"], batch_size=1)
            self.log("train/beta", out["beta"], batch_size=1)
        return loss

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        out = self.model(model_inputs(batch), num_rotations=self.model.cfg.num_rotations_train)
        loss = self.model.loss(out, batch["gt"])
        n = batch["gt"].shape[0]
        self.log("val/loss", loss, prog_bar=True, batch_size=n, sync_dist=True)
        if self.model.cfg.architecture == "rho":  # each kind's own, when batches mix them
            kind = "pinhole" if batch["views"].shape[1] == 1 else "pano"
            self.log(f"val/loss_{kind}", loss, batch_size=n, sync_dist=True)
        self._val.append(
            errors_m_deg(out["log_probs"], batch["gt"], self.model.cfg.bev_resolution_m)
        )

    def on_validation_epoch_end(self) -> None:
        if not self._val:
            return
        pos = np.concatenate([p for p, _ in self._val])
        yaw = np.concatenate([y for _, y in self._val])
        self._val.clear()
        for t, r in zip((1, 3, 5), recall(pos), strict=True):
            self.log(f"val/PR@{t}m", r)
        for t, r in zip((1, 3, 5), recall(yaw), strict=True):
            self.log(f"val/OR@{t}deg", r)

    def configure_optimizers(self) -> Any:
        opt = torch.optim.Adam(self.parameters(), lr=self.lr)
        if self.lr_schedule == "cosine":
            if not self.schedule_epochs:
                raise ConfigError("the cosine schedule needs its number of epochs")
            cos = torch.optim.lr_scheduler.CosineAnnealingLR(
                opt, T_max=self.schedule_epochs, eta_min=self.lr / 100.0
            )
            return {"optimizer": opt, "lr_scheduler": {"scheduler": cos, "interval": "epoch"}}
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=1)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "monitor": "val/loss"}}


class _PortableCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` whose state survives a moved run folder (a new machine, a
    checkout elsewhere, the folder committed to the repository): Lightning stores the
    absolute ``dirpath`` and, when it differs on resume, forgets the best score and
    writes ``last-v1.ckpt`` beside the old ``last.ckpt``. Here the saved paths are moved
    into the current folder, and ``last.ckpt`` is always overwritten.

    And ``last.ckpt`` is written after *every* validation: Lightning 2.6 writes it only
    when the monitored metric improved (a top-k save), so an interrupted run lost every
    epoch since its best one (two epochs, ~35 min of CPU, on 2026-12-17)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(enable_version_counter=False, **kwargs)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # after this epoch's own saves (the validation's, or the epoch end's): last.ckpt
        # unless one was written at this step already
        super().on_train_epoch_end(trainer, pl_module)
        if self.save_last and not self._should_skip_saving_checkpoint(trainer):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    @property
    def state_key(self) -> str:  # the plain ModelCheckpoint's key: old runs resume too
        return super().state_key.replace(type(self).__qualname__, "ModelCheckpoint", 1)

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        here = str(self.dirpath)
        state = dict(state_dict)

        def moved(p: Any) -> Any:
            return os.path.join(here, os.path.basename(p)) if isinstance(p, str) and p else p

        for k in ("best_model_path", "kth_best_model_path", "last_model_path"):
            if k in state:
                state[k] = moved(state[k])
        if isinstance(state.get("best_k_models"), dict):
            state["best_k_models"] = {moved(p): v for p, v in state["best_k_models"].items()}
        state["dirpath"] = here
        super().load_state_dict(state)


class _EpochSeed(Callback):
    """Fresh GPS offsets and variations every epoch, reproducible under the seed."""

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        loader = trainer.train_dataloader
        ds = getattr(loader, "dataset", None)
        if isinstance(ds, TrainingSamples):
            ds.set_epoch(trainer.current_epoch)


def make_loaders(cfg: TrainConfig, mcfg: ModelConfig) -> tuple[DataLoader[Any], DataLoader[Any]]:
    if cfg.variations == "all":  # all of the dataset's (a dataset of logs has only clean)
        from sequences.synth.dataset_reader import SynthDataset

        vars_ = SynthDataset(cfg.dataset).variations
    else:
        vars_ = variations.parse_names(cfg.variations)
    val_seed = cfg.seed + 1 if cfg.val_seed is None else cfg.val_seed
    train = TrainingSamples(
        cfg.dataset, mcfg, SampleConfig("train", vars_, cfg.max_offset_m, cfg.seed)
    )
    val = TrainingSamples(
        cfg.dataset,
        mcfg,
        SampleConfig("val", vars_, cfg.max_offset_m, val_seed, deterministic=True),
    )
    if cfg.val_frames is not None and cfg.val_frames < len(val):
        idx = np.linspace(0, len(val) - 1, cfg.val_frames).round().astype(int)
        val_set: Any = torch.utils.data.Subset(val, idx.tolist())
    else:
        idx = np.arange(len(val))
        val_set = val
    if cfg.pinhole_fraction > 0:
        for ds in (train, val):
            ds.cfg = dataclasses.replace(ds.cfg, pinhole_hfov_deg=cfg.pinhole_hfov_deg)
        n = cfg.batch_size
        f = cfg.pinhole_fraction
        return (
            DataLoader(train, batch_sampler=MixedBatches(list(range(len(train))), n, f, cfg.seed),
                       num_workers=cfg.num_workers),
            DataLoader(val, batch_sampler=MixedBatches(idx.tolist(), n, f, val_seed,
                                                       shuffle=False, drop_last=False),
                       num_workers=cfg.num_workers),
        )  # fmt: skip
    return (
        DataLoader(
            train,
            cfg.batch_size,
            sampler=EpochShuffle(len(train), cfg.seed),
            num_workers=cfg.num_workers,
            drop_last=True,
        ),
        DataLoader(val_set, cfg.batch_size, shuffle=False, num_workers=cfg.num_workers),
    )


def train(cfg: TrainConfig) -> Path:
    """Train, then export the best weights as ``<out>/model.safetensors``; returns that path."""
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    resume = Path(cfg.out) / "checkpoints" / "last.ckpt"
    resuming = cfg.resume and resume.exists()
    init = _warm_start(cfg.init_from) if cfg.init_from and not resuming else None
    # a warm start keeps its checkpoint's config; --set overrides apply on top of it (only
    # those that keep the weights' shapes, e.g. image_norm: load_state_dict checks). A
    # resumed run keeps the config it was started with (last.ckpt's), whatever its warm
    # start or preset was: Lightning restores the weights only, and the same weights under
    # another config (a 32 m BEV read as 16 m, another image normalization) train on wrongly
    mcfg = (
        _resumed_config(resume, cfg)
        if resuming
        else make_config(cfg.preset, list(cfg.overrides), base=init.cfg if init else None)
    )
    if init is not None:
        try:
            RhoModel(mcfg).load_state_dict(init.state_dict())
        except RuntimeError:
            raise ConfigError(
                f"--set {' '.join(cfg.overrides)} changes the shapes of {cfg.init_from}'s "
                "weights: cannot warm start from it"
            ) from None
    train_loader, val_loader = make_loaders(cfg, mcfg)  # checks the dataset first
    out = writable_folder(cfg.out)
    module = RhoLightning(
        config_to_dict(mcfg), cfg.lr, camera_heights(cfg.dataset), cfg.lr_schedule,
        cfg.schedule_epochs,
    )  # fmt: skip
    if init is not None:
        module.model.load_state_dict(init.state_dict())
        # the warm start's own validation (its own config) on the same frames: the number
        # to beat
        own = RhoLightning(config_to_dict(init.cfg), cfg.lr)
        own.model.load_state_dict(init.state_dict())
        base = L.Trainer(
            accelerator=cfg.accelerator, devices=1, logger=False, enable_checkpointing=False,
            enable_model_summary=False, enable_progress_bar=False,
        )  # fmt: skip
        metrics = base.validate(own, val_loader, verbose=False)[0]
        info = {"init_from": cfg.init_from, **{k: float(v) for k, v in metrics.items()}}
        atomic_write_text(out / "init_val.json", json.dumps(info, indent=2) + "\n")
        logger.info("warm start %s: val/loss %.3f", cfg.init_from, info.get("val/loss", np.nan))
    ckpt = _PortableCheckpoint(
        dirpath=str((out / "checkpoints").resolve()), monitor="val/loss", save_last=True,
        filename="best",
    )  # fmt: skip
    trainer = L.Trainer(
        default_root_dir=str(out),
        accelerator=cfg.accelerator,
        devices=cfg.devices if cfg.devices == "auto" else int(cfg.devices),
        strategy=cfg.strategy,
        max_epochs=cfg.max_epochs,
        max_steps=cfg.max_steps,
        max_time=timedelta(minutes=cfg.max_time_min) if cfg.max_time_min else None,
        callbacks=[
            ckpt,
            *(  # a cosine run's length is its schedule's: stopping early cuts off its tail
                [EarlyStopping("val/loss", patience=cfg.patience, check_on_train_epoch_end=False)]
                if cfg.lr_schedule == "plateau"
                else []
            ),
            _EpochSeed(),
        ],
        limit_train_batches=cfg.limit_train_batches,
        logger=CSVLogger(str(out), name="logs"),
        log_every_n_steps=10,
        deterministic=False,
        enable_model_summary=False,
    )
    t0 = time.time()
    trainer.fit(
        module,
        train_loader,
        val_loader,
        ckpt_path=str(resume) if resuming else None,
    )
    minutes = (time.time() - t0) / 60
    if trainer.global_rank != 0:
        return out / "model.safetensors"
    return export_run(
        out,
        {
            "train_config": asdict(cfg),
            "epochs": trainer.current_epoch,
            "global_steps": trainer.global_step,
            "train_minutes": round(minutes, 1),
        },
    )


def _resumed_config(last: Path, cfg: TrainConfig) -> ModelConfig:
    """The model config of the run whose ``last.ckpt`` is resumed. ``--set`` overrides
    must agree with it (a resume continues a run; it does not change its model)."""
    blob = torch.load(last, map_location="cpu", weights_only=True)  # no code from files
    saved = config_from_dict(blob["hyper_parameters"]["model_config"])
    asked = make_config(cfg.preset, list(cfg.overrides), base=saved)
    changed = [
        f"{f.name} {getattr(saved, f.name)!r} -> {getattr(asked, f.name)!r}"
        for f in dataclasses.fields(saved)
        if getattr(asked, f.name) != getattr(saved, f.name)
    ]
    hp = blob["hyper_parameters"]
    schedule = (hp.get("lr_schedule", "plateau"), hp.get("schedule_epochs"), hp.get("lr"))
    # Lightning restores the optimizer's and the schedule's state from last.ckpt
    if schedule != (cfg.lr_schedule, cfg.schedule_epochs, cfg.lr):
        raise ConfigError(
            f"--resume continues {last} on its learning-rate schedule ({schedule[0]}"
            + (f" over {schedule[1]} epochs" if schedule[1] else "")
            + f" from lr {schedule[2]:g}): give the same --lr-schedule, --max-epochs and --lr"
        )
    if changed:
        raise ConfigError(
            f"--resume continues {last} with the model config it was trained with; "
            f"--set would change {', '.join(changed)} (start a new --out to change it)"
        )
    logger.info("resuming %s (%s, depth_max_m %g)", last, saved.name, saved.depth_max_m)
    return saved


def _warm_start(path: str) -> RhoModel:
    """The model of a rho-track checkpoint (``shipped`` / ``shipped-pinhole``: the bundled
    panoramic / pinhole one), to continue training from (its config wins over
    ``preset``/``overrides``; a resumed run takes its weights from last.ckpt instead)."""
    shipped = {"shipped": "equirectangular", "shipped-pinhole": "pinhole"}
    model, _ = load_checkpoint(shipped_checkpoint(shipped[path]) if path in shipped else path)
    return model


def camera_heights(dataset: str | os.PathLike[str]) -> list[float] | None:
    """``[lo, hi]``: how high above the ground the cameras of a dataset's training split
    are (m; ``localize`` warns of a log's camera outside them), None if it has no frames."""
    from sequences.synth.dataset_reader import SynthDataset

    h = np.asarray(SynthDataset(dataset).split("train").camera_height, np.float64)
    return [round(float(h.min()), 2), round(float(h.max()), 2)] if h.size else None


def export_run(
    out: str | Path,
    info: dict[str, Any] | None = None,
    dataset: str | os.PathLike[str] | None = None,
) -> Path:
    """Export the best checkpoint of a run folder (or its last one, if no validation has
    run) as ``<out>/model.safetensors``; an interrupted run can be exported the same way.
    The info records the training cameras' heights (from the run, else ``dataset``'s) and,
    without a ``train_config`` in ``info``, ``dataset`` as the training data."""
    out = Path(out)
    ckpts = out / "checkpoints"
    best = ckpts / "best.ckpt" if (ckpts / "best.ckpt").exists() else ckpts / "last.ckpt"
    if not best.exists():
        raise ConfigError(f"{out}: no checkpoints/best.ckpt or last.ckpt to export")
    # PyTorch's restricted unpickler: tensors and plain containers, never code
    blob = torch.load(best, map_location="cpu", weights_only=True)
    module = RhoLightning(**blob["hyper_parameters"])
    module.load_state_dict(blob["state_dict"])
    cb: dict[str, Any] = next(
        (v for k, v in blob.get("callbacks", {}).items() if "ModelCheckpoint" in k), {}
    )
    heights = blob["hyper_parameters"].get("camera_heights_m")
    if heights is None and dataset is not None:
        heights = camera_heights(dataset)
    info = dict(info or {})
    if "train_config" not in info and dataset is not None:
        # an export of a run folder alone (``--export-only``): the dataset it names
        info["train_config"] = {"dataset": str(dataset), "variations": None}
    full = {
        **info,
        "camera_heights_m": heights,
        "exported_from": best.name,
        "checkpoint_epoch": blob.get("epoch"),
        "checkpoint_step": blob.get("global_step"),
        "best_val_loss": float(cb["best_model_score"])
        if cb.get("best_model_score") is not None
        else None,
        "hardware": _hardware(),
    }
    path = save_checkpoint(out / "model.safetensors", module.model, 1.0, full)
    atomic_write_text(out / "train_info.json", json.dumps(full, indent=2, default=str) + "\n")
    logger.info("exported %s", path)
    return path


def _hardware() -> str:
    if torch.cuda.is_available():
        return torch.cuda.get_device_name(0)
    import platform

    cpu = platform.processor() or "CPU"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu} ({torch.get_num_threads()} threads)"
