"""Resuming a run replays the data order an uninterrupted run has (rho_track.learn.train
EpochShuffle): the permutation is a pure function of (seed, epoch), and Lightning's resume
restores the epoch that selects it."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from rho_track.learn.samplers import EpochShuffle


def test_epoch_permutations_depend_only_on_seed_and_epoch() -> None:
    a, b = EpochShuffle(12, seed=3), EpochShuffle(12, seed=3)
    a.set_epoch(0)
    first = list(a)
    a.set_epoch(1)
    second = list(a)
    b.set_epoch(1)
    assert sorted(first) == list(range(12)) and sorted(second) == list(range(12))
    assert first != second and list(b) == second  # fresh per epoch, independent of history
    c = EpochShuffle(12, seed=4)
    c.set_epoch(1)
    assert list(c) != second


class _Index(Dataset[torch.Tensor]):
    def __len__(self) -> int:
        return 16

    def __getitem__(self, i: int) -> torch.Tensor:
        return torch.tensor([float(i)])


class _Recorder(L.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(1, 1)
        self.seen: dict[int, list[int]] = {}

    def training_step(self, batch: torch.Tensor, batch_idx: int) -> torch.Tensor:
        self.seen.setdefault(self.current_epoch, []).extend(int(v) for v in batch[:, 0])
        return self.lin(batch).square().mean()

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.01)


def _fit(root: Path, epochs: int, ckpt: str | None = None) -> _Recorder:
    module = _Recorder()
    loader = DataLoader(_Index(), batch_size=4, sampler=EpochShuffle(16, seed=0))
    trainer = L.Trainer(
        default_root_dir=str(root),
        max_epochs=epochs,
        limit_train_batches=2,  # half an epoch each, as the studies' limited epochs
        accelerator="cpu",
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(module, loader, ckpt_path=ckpt)
    if ckpt is None:
        trainer.save_checkpoint(root / f"epoch{epochs}.ckpt")
    return module


def test_a_resumed_run_sees_the_uninterrupted_order(tmp_path: Path) -> None:
    whole = _fit(tmp_path / "whole", 3)
    _fit(tmp_path / "part", 2)
    resumed = _fit(tmp_path / "resumed", 3, str(tmp_path / "part" / "epoch2.ckpt"))
    assert list(resumed.seen) == [2]
    assert resumed.seen[2] == whole.seen[2]
    assert whole.seen[2] != whole.seen[0]  # and not epoch 0's batches again
