"""The training loaders' batch order: a pure function of (seed, epoch), so a run resumed
at epoch e replays exactly the order an uninterrupted run has there."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch


class EpochShuffle(torch.utils.data.Sampler[int]):
    """A fresh permutation every epoch, a pure function of (seed, epoch): a run resumed at
    epoch e replays exactly the order an uninterrupted run has there (a seeded
    ``shuffle=True`` loader restarts its generator and repeats epoch 0's order). Lightning
    calls ``set_epoch`` at the start of every epoch."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=g).tolist())


class MixedBatches(torch.utils.data.Sampler[list[tuple[int, str]]]):
    """Batches of ``(index, kind)`` keys over ``indices``: each batch is all ``"pinhole"``
    (with probability ``fraction``) or all ``"panorama"``, drawn from (seed, epoch, batch),
    in a fresh order every epoch (``shuffle``, as ``EpochShuffle``) or in the given one."""

    def __init__(
        self, indices: list[int], batch_size: int, fraction: float, seed: int,
        shuffle: bool = True, drop_last: bool = True,
    ) -> None:  # fmt: skip
        self.indices, self.batch_size, self.fraction = list(indices), batch_size, fraction
        self.seed, self.shuffle, self.drop_last, self.epoch = seed, shuffle, drop_last, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        n, b = len(self.indices), self.batch_size
        return n // b if self.drop_last else -(-n // b)

    def __iter__(self) -> Iterator[list[tuple[int, str]]]:
        order = self.indices
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
            order = [self.indices[i] for i in torch.randperm(len(order), generator=g).tolist()]
        epoch = self.epoch if self.shuffle else 0
        for j in range(len(self)):
            batch = order[j * self.batch_size : (j + 1) * self.batch_size]
            rng = np.random.default_rng([self.seed, epoch, j])
            kind = "pinhole" if rng.random() < self.fraction else "panorama"
            yield [(i, kind) for i in batch]
