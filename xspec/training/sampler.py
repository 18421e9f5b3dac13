"""The data order of an epoch: a function of (seed, epoch) only, split over DDP ranks."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class EpochSampler(Sampler[int]):
    """The data order of one epoch: a permutation seeded by (seed, epoch), split over ranks.

    Rank r takes every world-th index starting at r, so for a per-rank batch of B/world the
    union of the ranks' batches at step k is the single-process batch k of size B.
    """

    def __init__(self, n: int, seed: int, rank: int = 0, world: int = 1) -> None:
        self.n, self.seed, self.rank, self.world = n, seed, rank, world
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _order(self) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        perm = torch.randperm(self.n, generator=g).tolist()
        usable = self.n - self.n % self.world
        return perm[self.rank : usable : self.world]

    def __iter__(self) -> Iterator[int]:
        return iter(self._order())

    def __len__(self) -> int:
        return self.n // self.world
